import numpy as np
import pytest
import torch

from ohil.models.images import images_to_tensor
from ohil.models.phase import PhaseNetConfig, PhasePredictor
from ohil.train.phase import masked_mse


def _frames(t=7, size=32, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (t, size, size, 3), dtype=np.uint8)


def test_streaming_equals_whole_prefix_and_resets():
    torch.manual_seed(0)
    net = PhasePredictor(PhaseNetConfig(image_size=(32, 32))).eval()
    frames = _frames()
    whole = net(images_to_tensor(frames)[None])[0]
    net.reset()
    streamed = torch.tensor([net.step(f) for f in frames])
    torch.testing.assert_close(streamed, whole, rtol=1e-5, atol=1e-5)
    net.reset()
    again = torch.tensor([net.step(f) for f in frames[3:]])
    torch.testing.assert_close(again, net(images_to_tensor(frames[3:])[None])[0], rtol=1e-5, atol=1e-5)
    assert not torch.allclose(again[0], whole[3])  # a reset really forgets


def test_paper_architecture():
    net = PhasePredictor(PhaseNetConfig(image_size=(64, 64)))
    convs = [m for m in net.encoder if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 5 and all(c.out_channels == 64 and c.kernel_size == (3, 3) for c in convs)
    assert net.lstm.hidden_size == 50 and net.lstm.input_size == net.features
    assert any(isinstance(m, torch.nn.SiLU) for m in net.encoder)
    assert sum(isinstance(m, torch.nn.Dropout) and m.p == 0.5 for m in net.encoder) == 1
    paper = PhasePredictor(PhaseNetConfig(image_size=(64, 64), dropout_placement="every-conv"))
    assert sum(isinstance(m, torch.nn.Dropout) for m in paper.encoder) == 5


def test_inference_agrees_with_training_better_than_the_every_conv_placement():
    """Eval-mode phases should match the mean of training-mode phases; dropout inside
    every normalised conv layer (the paper's wording) breaks that, ours much less."""

    def gap(placement):
        torch.manual_seed(0)
        net = PhasePredictor(PhaseNetConfig(image_size=(32, 32), dropout_placement=placement))
        x = images_to_tensor(_frames(5))[None]
        with torch.no_grad():
            net.eval()
            exact = net(x)
            net.train()
            mean = torch.stack([net(x) for _ in range(300)]).mean(0)
        return float((mean - exact).abs().mean())

    assert gap("features") < 0.5 * gap("every-conv")


def test_masked_mse_ignores_padding():
    pred = torch.tensor([[0.5, 1.0, 9.0]])
    target = torch.tensor([[0.5, 1.0, 0.0]])
    assert float(masked_mse(pred, target, torch.tensor([[True, True, False]]))) == 0.0


def test_bad_frames_are_refused():
    net = PhasePredictor(PhaseNetConfig(image_size=(32, 32)))
    with pytest.raises(ValueError, match="48x48 but this phase predictor was built for 32x32"):
        net.encode(images_to_tensor(_frames(1, 48))[None])
    with pytest.raises(ValueError, match=r"\(16, 16, 3\) for this phase predictor, which reads 32x32: render at 32x32"):
        net.step(_frames(1, 16)[0])
    with pytest.raises(ValueError, match="uint8"):
        images_to_tensor(np.zeros((4, 32, 32, 3), np.float32))


def test_larger_frames_are_area_resized_to_the_input():
    """Render once and resize: frames of twice the input size give the phases of their
    area-resized copies, streamed and cached alike."""
    from ohil.video import fit_frames

    torch.manual_seed(0)
    net = PhasePredictor(PhaseNetConfig(image_size=(32, 32))).eval()
    big = _frames(6, 64)
    small = fit_frames(big, (32, 32))
    assert small.shape == (6, 32, 32, 3) and not np.array_equal(small, big[:, ::2, ::2])
    torch.testing.assert_close(net.frame_features(big), net.frame_features(small))
    streams = []
    for frames in (big, small):
        net.reset()
        streams.append([net.step(f) for f in frames])
    assert streams[0] == streams[1]


def test_vgg16_first_layer_from_a_local_file(tmp_path):
    net = PhasePredictor(PhaseNetConfig(image_size=(32, 32)))
    w, b = torch.randn(64, 3, 3, 3), torch.randn(64)
    torch.save(
        {"features.0.weight": w, "features.0.bias": b, "features.2.weight": torch.randn(64, 64, 3, 3)},
        tmp_path / "vgg.pth",
    )
    net.load_vgg16_first_layer(tmp_path / "vgg.pth")
    torch.testing.assert_close(net.encoder[0].weight, w)
    torch.save({"features.0.weight": torch.randn(32, 3, 3, 3), "features.0.bias": b}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="expected \\(64, 3, 3, 3\\)"):
        net.load_vgg16_first_layer(tmp_path / "bad.pth")


def test_small_encoder_with_remaining_output_streams_like_the_whole_prefix():
    torch.manual_seed(0)
    cfg = PhaseNetConfig(image_size=(32, 32), encoder="small", output="remaining", channels=8, feature_dim=16)
    net = PhasePredictor(cfg).eval()
    frames = _frames(9)
    whole = net(images_to_tensor(frames)[None])[0]
    net.reset()
    streamed = torch.tensor([net.step(f) for f in frames])
    torch.testing.assert_close(streamed, whole, rtol=1e-5, atol=1e-5)
    # Feeding precomputed per-frame features gives the same phases as the frames.
    feats = net.frame_features(frames)
    net.reset()
    torch.testing.assert_close(torch.tensor([net.step_features(f) for f in feats]), whole, rtol=1e-5, atol=1e-5)


def test_remaining_output_is_the_phase_t_over_t_plus_frames_left():
    net = PhasePredictor(PhaseNetConfig(image_size=(32, 32), encoder="small", output="remaining", remaining_clip=10))
    t = torch.arange(1.0, 6.0)
    left = torch.tensor([4.0, 3.0, 2.0, 1.0, 0.0])  # a 5-frame primitive, predicted exactly
    raw = torch.stack([torch.zeros(5), left / 10], -1)
    torch.testing.assert_close(net.phase_of(raw, t), t / 5)
    assert float(net.phase_of(torch.tensor([[0.3, -0.2]]), torch.tensor(3.0))[0]) == 1.0  # nothing left: exactly 1


def test_phase_targets_and_first_crossing():
    from ohil.train.phase import first_crossing_errors, phase_targets

    phase, left, mask = phase_targets(torch.tensor([4, 2]), 4, clip=2)
    torch.testing.assert_close(phase[0], torch.tensor([0.25, 0.5, 0.75, 1.0]))
    torch.testing.assert_close(left[0], torch.tensor([1.0, 1.0, 0.5, 0.0]))  # 3, 2 clipped at 2; 1; 0
    assert mask.tolist() == [[True] * 4, [True, True, False, False]] and float(phase[1, 2]) == 0
    curves = torch.tensor([[0.1, 0.99, 0.5, 1.0], [0.2, 0.5, 0.6, 0.7], [0.1, 0.3, 0.98, 0.0]])
    assert first_crossing_errors(curves, torch.tensor([4, 4, 3])) == [2, 4, 0]


def test_vgg16_refused_for_the_small_encoder(tmp_path):
    net = PhasePredictor(PhaseNetConfig(image_size=(32, 32), encoder="small"))
    torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3), "features.0.bias": torch.zeros(64)}, tmp_path / "v.pt")
    with pytest.raises(ValueError, match="paper's encoder"):
        net.load_vgg16_first_layer(tmp_path / "v.pt")
