"""One shot on perceive-then-act: the demo encoder reads frames only, and learns from pairs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ohil.config import BCConfig
from ohil.data.dataset import PrimitiveDataset
from ohil.errors import UserError
from ohil.learners import load_learner
from ohil.meta.adapt import Demo
from ohil.models.demo_encoder import DemoEncoder, DemoEncoderConfig, colour_stats, frame_indices, look_loss


def test_the_encoder_reads_evenly_spaced_frames_from_first_to_last():
    np.testing.assert_array_equal(frame_indices(10, 4), [0, 3, 6, 9])
    np.testing.assert_array_equal(frame_indices(1, 3), [0, 0, 0])
    with pytest.raises(UserError, match="empty"):
        frame_indices(0, 4)


@pytest.mark.parametrize("pool", ["attention", "lstm"])
def test_the_encoders_push_flag_is_a_probability_and_its_input_is_checked(pool):
    enc = DemoEncoder(DemoEncoderConfig(image_size=(32, 32), pool=pool))
    frames = torch.rand(3, 4, 3, 32, 32) * 10
    out = enc(frames)
    assert out.shape == (3, 17) and torch.all((out[:, 16] > 0) & (out[:, 16] < 1))
    # Both know each frame's place in the demo (the LSTM by its order, attention by an input):
    # the same frames reversed are another demonstration.
    assert not torch.allclose(enc(frames.flip(1)), out)
    with pytest.raises(UserError, match="4 frames of 32x32"):
        enc(torch.rand(1, 3, 3, 32, 32))
    with pytest.raises(UserError, match="attention or lstm"):
        DemoEncoderConfig(pool="mean")


def test_the_colour_maps_read_the_colour_under_them():
    """A frame of one colour gives that colour's mean and no spread, whatever the map looks at;
    a frame half red and half blue, read by a map on the red half, gives red."""
    enc = DemoEncoder(DemoEncoderConfig(image_size=(32, 32), colour_maps=2))
    images = torch.zeros(1, 3, 32, 32)
    images[:, 0] = 0.8
    images[:, 2] = 0.3
    stats = colour_stats(images, torch.randn(1, 2, 8, 8)).reshape(2, 6)
    torch.testing.assert_close(stats[:, :3], torch.tensor([[0.8, 0.0, 0.3]] * 2))
    assert torch.all(stats[:, 3:] < 2e-3)
    images = torch.zeros(1, 3, 32, 32)
    images[:, 0, :, :16], images[:, 2, :, 16:] = 1.0, 1.0
    logits = torch.zeros(1, 2, 8, 8)
    logits[:, 0, :, :4] = 50.0  # map 0 looks at the left (red) half
    stats = colour_stats(images, logits).reshape(2, 6)
    torch.testing.assert_close(stats[0, :3], torch.tensor([1.0, 0.0, 0.0]), atol=1e-4, rtol=0)
    frames = torch.rand(2, 4, 3, 32, 32, requires_grad=True)
    out = enc(frames)
    assert out.shape == (2, 17)
    out.sum().backward()
    assert enc.colour_linear.weight.grad.abs().sum() > 0 and enc.colour_logits.weight.grad.abs().sum() > 0
    with pytest.raises(UserError, match="colour_maps"):
        DemoEncoderConfig(colour_maps=-1)


def test_the_look_loss_is_least_where_the_map_looks_at_the_labelled_point():
    """Maps peaked at the labelled pixel beat maps peaked elsewhere; a masked point counts
    for nothing."""
    logits = torch.zeros(1, 4, 2, 16, 16)
    uv = torch.tensor([[[10.0, 30.0], [50.0, 6.0]]])  # 64x64 image pixels -> grid (2, 7) and (12, 1)
    right, wrong = logits.clone(), logits.clone()
    right[0, 0, 0, 7, 2] = right[0, 0, 1, 1, 12] = 8.0
    wrong[0, 0, 0, 2, 7] = wrong[0, 0, 1, 12, 1] = 8.0
    both = torch.ones(1, 2)
    assert look_loss(right, uv, both, (64, 64)) < look_loss(wrong, uv, both, (64, 64))
    only_second = torch.tensor([[0.0, 1.0]])
    mixed = right.clone()
    mixed[0, 0, 0] = wrong[0, 0, 0]
    torch.testing.assert_close(look_loss(mixed, uv, only_second, (64, 64)), look_loss(right, uv, only_second, (64, 64)))
    # Later frames' maps are not taught.
    later = right.clone()
    later[0, 1:] = torch.randn(3, 2, 16, 16)
    torch.testing.assert_close(look_loss(later, uv, both, (64, 64)), look_loss(right, uv, both, (64, 64)))


@pytest.fixture(scope="module")
def encoder_run(tiny, tmp_path_factory):
    """A perception body (with the displaced goal, as the default body has) and a demo encoder on
    it, two steps each, on the tiny data."""
    from ohil.train.encoder import EncoderOptions, EncoderTrainable
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    root = tmp_path_factory.mktemp("encoder")
    cfg = BCConfig(steps=2, batch_size=4, shift=0)
    body = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(displaced_goal=True))
    train(body, LoopConfig(steps=2, eval_every=2), root / "body")
    task = EncoderTrainable(PrimitiveDataset(tiny), cfg, 0, EncoderOptions(body=str(root / "body"), frames=4))
    train(task, LoopConfig(steps=2, eval_every=2), root / "encoder")
    return task, root


def test_adapting_reads_the_demos_frames_and_nothing_else(encoder_run):
    """Garbage in a demo's states and actions leaves the context unchanged; a task is refused."""
    _, root = encoder_run
    learner, ckpt = load_learner(root / "encoder")
    assert learner.kind == "demo-encoder" and learner.reads == frozenset() and not learner.needs_actions
    body = ckpt["config"]["task"]["body_source"]  # which training made the body it was fitted to
    assert body["git_rev"] == load_learner(root / "body")[1]["config"]["provenance"]["git_rev"]
    images = torch.rand(12, 3, 32, 32)
    clean = learner.adapt_to(Demo(images))["context"]
    poisoned = learner.adapt_to(Demo(images, torch.full((12, 4), 1e6), torch.full((12, 4), float("nan"))))["context"]
    torch.testing.assert_close(clean, poisoned, rtol=0, atol=0)
    assert not torch.equal(clean, learner.adapt_to(Demo(torch.rand(12, 3, 32, 32)))["context"])
    with pytest.raises(UserError, match="one-shot"):
        learner.adapt_to(Demo(images), task=np.zeros(17, np.float32))
    a = learner.act(learner.adapt_to(Demo(images)), torch.rand(2, 3, 32, 32), torch.rand(2, 4))
    assert a.shape == (2, 4) and torch.all(a.abs() <= 1)
    # No adaptation: the training demos' mean descriptor (or zeros), never a demo's.
    assert torch.count_nonzero(learner.unadapted()["context"]) > 0
    assert torch.count_nonzero(learner.zero_context()["context"]) == 0


def test_the_body_stays_frozen_and_the_encoder_fits_a_batch(encoder_run):
    """The meta-objective through the context trains the encoder alone: with no descriptor
    target the perception's loss on a fixed batch of pairs still falls (the body is frozen,
    so only the context can lower it), with it the context nears the descriptor, and no body
    weight moves."""
    task, _ = encoder_run
    model = task.model
    body_before = {k: v.clone() for k, v in model.body.state_dict().items()}
    batch = task.sample_batch(0)
    for weight in (0.0, 1.0):
        task.options.descriptor_weight = weight
        opt = torch.optim.Adam([p for p in model.encoder.parameters()], lr=3e-3)
        first = None
        for _ in range(60):
            loss, parts = task.loss(model, batch)
            first = first or {**parts, "loss": float(loss.detach())}
            opt.zero_grad()
            loss.backward()
            opt.step()
        if weight == 0:
            assert float(loss.detach()) < 0.97 * first["loss"]
        else:
            assert parts["descriptor_mse"] < 0.5 * first["descriptor_mse"]
    for k, v in model.body.state_dict().items():
        torch.testing.assert_close(v, body_before[k], rtol=0, atol=0)


def test_with_a_body_lr_scale_the_perception_learns_beside_the_encoder_and_the_controller_does_not(
    encoder_run, tiny, tmp_path
):
    """``--body-lr-scale``: the loop gives the body's perception its own parameter group at that
    share of the rate; the perception's weights move, the controller's stay, and the run
    records the scale. Without a perception loss there is nothing to train the body by."""
    from ohil.train.encoder import EncoderOptions, EncoderTrainable
    from ohil.train.loop import LoopConfig, train

    _, root = encoder_run
    cfg = BCConfig(steps=3, batch_size=4, shift=0)
    options = EncoderOptions(body=str(root / "body"), frames=4, body_lr_scale=0.5)
    task = EncoderTrainable(PrimitiveDataset(tiny), cfg, 0, options)
    groups = task.param_groups()
    assert [g["lr_scale"] for g in groups] == [1.0, 0.5]
    assert {id(p) for p in groups[1]["params"]} == {id(p) for p in task.model.body.perception.parameters()}
    assert not {id(p) for p in groups[0]["params"]} & {id(p) for p in task.model.body.parameters()}
    before = {k: v.clone() for k, v in task.model.body.state_dict().items()}
    train(task, LoopConfig(steps=3, eval_every=3, lr=1e-3), tmp_path / "tuned")
    after = task.model.body.state_dict()
    moved = [k for k in before if not torch.equal(before[k], after[k])]
    assert any(k.startswith("perception.") for k in moved)
    assert not [k for k in moved if k.startswith("controller.")]
    learner, ckpt = load_learner(tmp_path / "tuned")  # the tuned body travels in the learner's checkpoint
    assert ckpt["config"]["task"]["options"]["body_lr_scale"] == 0.5
    for k, v in learner.body.state_dict().items():
        torch.testing.assert_close(v, after[k], rtol=0, atol=0)
    with pytest.raises(UserError, match="--body-lr-scale"):
        EncoderOptions(body_lr_scale=0.5, perception_weight=0.0)


def test_a_body_of_the_wrong_kind_is_refused_by_name(tiny, tmp_path):
    from ohil.train.bc import OracleTrainable
    from ohil.train.encoder import EncoderOptions, EncoderTrainable
    from ohil.train.loop import LoopConfig, train

    train(OracleTrainable(PrimitiveDataset(tiny), BCConfig(steps=1, batch_size=4, shift=0), 0),
          LoopConfig(steps=1, eval_every=1), tmp_path / "oracle")  # fmt: skip
    with pytest.raises(UserError, match="--body .*oracle-state.*train conditioned"):
        EncoderTrainable(
            PrimitiveDataset(tiny), BCConfig(steps=1, shift=0), 0, EncoderOptions(body=str(tmp_path / "oracle"))
        )
    with pytest.raises(UserError, match="--embodiment"):
        EncoderOptions(embodiment="hand")


def _small_daml():
    from ohil.learners.daml_body import DAMLBodyConfig, DAMLBodyPolicy
    from ohil.learners.oracle import OracleConfig
    from ohil.learners.perception import PerceiveActConfig
    from ohil.models.perception import PerceptionConfig
    from ohil.sim.camera import camera_model

    perception = PerceptionConfig(
        image_size=(16, 16), filters=4, conv_layers=2, hidden=8, camera=camera_model("far").to_dict()
    )
    body = PerceiveActConfig(perception, OracleConfig(state_dim=4, privileged_dim=8, action_dim=4, hidden=16))
    torch.manual_seed(0)
    return DAMLBodyPolicy(DAMLBodyConfig(body, demo_frames=3, alpha=0.5))


def _small_encoder(refine_steps: int):
    from ohil.learners.encoder import DemoEncoderPolicy, EncoderLearnerConfig
    from ohil.learners.oracle import OracleConfig
    from ohil.learners.perception import PerceiveActConfig
    from ohil.models.perception import PerceptionConfig
    from ohil.sim.camera import camera_model

    perception = PerceptionConfig(
        image_size=(16, 16), filters=4, conv_layers=2, hidden=8, camera=camera_model("far").to_dict()
    )
    body = PerceiveActConfig(perception, OracleConfig(state_dim=4, privileged_dim=8, action_dim=4, hidden=16))
    encoder = DemoEncoderConfig(image_size=(16, 16), filters=4, hidden=8, colour_maps=2)
    torch.manual_seed(0)
    config = EncoderLearnerConfig(body, encoder, refine_steps=refine_steps, refine_lr=0.05, refine_anchor=0.0)
    return DemoEncoderPolicy(config)


@pytest.mark.parametrize("push", [False, True])
def test_the_refinement_moves_the_context_toward_what_the_encoder_looked_at(push):
    """Adapting refines the encoded context so that the body's heat maps on the demo's first
    frame peak nearer the encoder's looks (their cross-entropy falls); only the object's and
    the receptacle's entries move (on a push, the receptacle's alone), the body's weights get
    no gradient, and garbage in the demo's states and actions changes nothing."""
    from ohil.models.perception import heatmap_cross_entropy, heatmap_targets

    model = _small_encoder(refine_steps=15)
    with torch.no_grad():  # make the encoded push flag what the case needs
        model.encoder.head[-1].bias[16] = 10.0 if push else -10.0
        model.encoder.colour_linear.bias[16] = 0.0
    images = torch.rand(6, 3, 16, 16, generator=torch.Generator().manual_seed(2))
    frames = model.demo_frames(images)
    encoded, logits = model.encoder.encode(frames)
    encoded, look = encoded[0].detach(), logits[0, 0].detach()
    refined = model.adapt_to(Demo(images))["context"]
    poisoned = model.adapt_to(Demo(images, torch.full((6, 4), 1e6), torch.full((6, 4), float("nan"))))["context"]
    torch.testing.assert_close(refined, poisoned, rtol=0, atol=0)
    moved = (refined - encoded).abs() > 0
    assert moved[10:16].any() and not moved[16]
    assert moved[0:10].any() != push
    assert all(p.grad is None for p in model.body.parameters())
    points = [1] if push else [0, 1]
    prob = torch.softmax(look[:2].flatten(1), -1).reshape(2, 16, 16)
    v, u = torch.meshgrid(torch.arange(16) + 0.5, torch.arange(16) + 0.5, indexing="ij")
    uv = torch.stack([(prob * u).sum((1, 2)), (prob * v).sum((1, 2))], -1)[points][None]

    def ce(context):
        with torch.no_grad():
            maps = model.body.perception.heatmap_logits(frames[0, :1], context[None])[:, points]
        return float(heatmap_cross_entropy(maps, heatmap_targets(uv, (16, 16), maps.shape[-2:], 1.0)).sum())

    assert ce(refined) < ce(encoded)
    model.config.refine_steps = 0  # no refinement: the encoder's own context
    torch.testing.assert_close(model.adapt_to(Demo(images))["context"], encoded)


def test_damls_meta_gradient_through_the_inner_step_matches_finite_differences():
    """The outer loss's derivative in the learned step sizes and in L_psi (which only the
    inner step's gradient carries: second order) against central differences, in float64."""
    model = _small_daml().double()
    g = torch.Generator().manual_seed(1)
    frames = torch.rand(2, 3, 3, 16, 16, generator=g, dtype=torch.float64)
    states = torch.rand(2, 3, 4, generator=g, dtype=torch.float64)
    actions = torch.rand(2, 3, 4, generator=g, dtype=torch.float64) * 2 - 1
    robot = torch.tensor([True, False])
    outer = torch.rand(4, 3, 16, 16, generator=g, dtype=torch.float64)
    outer_states = torch.rand(4, 4, generator=g, dtype=torch.float64)
    privileged = torch.rand(4, 8, generator=g, dtype=torch.float64) * 0.2
    privileged[:, 7] = 0

    def outer_loss():
        ctx = model.contexts(frames, states, actions, robot, create_graph=True).repeat_interleave(2, 0)
        return model.body.perception.loss(outer, outer_states, ctx, privileged)[0]

    for param, index in ((model.log_alpha, 3), (model.psi.weight, (1, 2))):
        (grad,) = torch.autograd.grad(outer_loss(), param)
        h = 1e-5
        with torch.no_grad():
            param[index] += h
        up = float(outer_loss().detach())
        with torch.no_grad():
            param[index] -= 2 * h
        down = float(outer_loss().detach())
        with torch.no_grad():
            param[index] += h
        numeric = (up - down) / (2 * h)
        assert grad[index].item() == pytest.approx(numeric, rel=1e-4, abs=1e-9)
        assert abs(numeric) > 1e-8  # the check is not of a zero


def test_daml_adapts_from_a_robot_demo_or_a_video_and_is_told_nothing():
    from ohil.meta.adapt import Demo

    model = _small_daml()
    images = torch.rand(7, 3, 16, 16)
    robot = model.adapt_to(Demo(images, torch.rand(7, 4), torch.rand(7, 4)))["context"]
    video = model.adapt_to(Demo(images))["context"]
    start = model.unadapted()["context"]
    assert not torch.allclose(robot, start) and not torch.allclose(video, start) and not torch.allclose(robot, video)
    with pytest.raises(UserError, match="one-shot"):
        model.adapt_to(Demo(images), task=np.zeros(17, np.float32))
    assert model.reads == frozenset() and model.act({"context": robot}, images[:2], torch.rand(2, 4)).shape == (2, 4)


def test_daml_trains_through_the_shared_command_on_the_frozen_body(encoder_run, tiny):
    """`ohil train encoder --learner daml` in process: a run that loads as daml-perception,
    starts from the mean training descriptor, and leaves the body's weights as they were."""
    from ohil.meta.adapt import Demo
    from ohil.train.encoder import EncoderOptions, EncoderTrainable
    from ohil.train.loop import LoopConfig, train

    _, root = encoder_run
    task = EncoderTrainable(
        PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=2, shift=0), 0,
        EncoderOptions(body=str(root / "body"), frames=2, learner="daml"),
    )  # fmt: skip
    torch.testing.assert_close(task.model.context0.detach(), task.model.mean_context)
    train(task, LoopConfig(steps=2, eval_every=2), root / "daml")
    learner, ckpt = load_learner(root / "daml")
    assert learner.kind == "daml-perception" and ckpt["config"]["task"]["options"]["learner"] == "daml"
    body, _ = load_learner(root / "body")
    for k, v in body.state_dict().items():
        torch.testing.assert_close(learner.body.state_dict()[k], v, rtol=0, atol=0)
    context = learner.adapt_to(Demo(torch.rand(6, 3, 32, 32), torch.rand(6, 4), torch.rand(6, 4)))["context"]
    assert context.shape == (17,) and torch.isfinite(context).all()


def test_the_look_and_descriptor_alone_train_the_encoder_without_the_body(encoder_run, tiny):
    """--perception-weight 0 (pre-training): no pass through the body, the look's
    cross-entropy falls on a fixed batch; a look without colour maps is refused."""
    from ohil.train.encoder import EncoderOptions, EncoderTrainable

    _, root = encoder_run
    options = EncoderOptions(body=str(root / "body"), frames=2, colour_maps=2, look_weight=1.0, perception_weight=0.0)
    task = EncoderTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=4, shift=0), 0, options)
    batch = task.sample_batch(0)
    opt = torch.optim.Adam(task.model.encoder.parameters(), lr=3e-3)
    first = None
    for _ in range(30):
        loss, parts = task.loss(task.model, batch)
        first = first or parts
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert "heatmap_ce" not in parts and parts["look_ce"] < 0.8 * first["look_ce"]
    with pytest.raises(UserError, match="--colour-maps 2"):
        EncoderOptions(look_weight=1.0)
    with pytest.raises(UserError, match="DAML"):
        EncoderOptions(learner="daml", perception_weight=0.0)


def test_init_starts_the_encoder_from_an_earlier_run_and_refuses_one_that_does_not_fit(encoder_run, tiny, tmp_path):
    from ohil.train.encoder import EncoderOptions, EncoderTrainable

    _, root = encoder_run
    earlier, _ = load_learner(root / "encoder")
    cfg = BCConfig(steps=2, batch_size=4, shift=0)
    task = EncoderTrainable(
        PrimitiveDataset(tiny), cfg, 0, EncoderOptions(body=str(root / "body"), frames=2, init=str(root / "encoder"))
    )
    for k, v in earlier.encoder.state_dict().items():
        torch.testing.assert_close(task.model.encoder.state_dict()[k], v, rtol=0, atol=0)
    assert task.config()["init_source"]["path"].endswith("best.pt") or task.config()["init_source"]["step"] >= 0
    with pytest.raises(UserError, match="--colour-maps"):
        EncoderTrainable(
            PrimitiveDataset(tiny), cfg, 0,
            EncoderOptions(body=str(root / "body"), frames=2, colour_maps=2, init=str(root / "encoder")),
        )  # fmt: skip
    with pytest.raises(UserError, match="--init"):
        EncoderTrainable(
            PrimitiveDataset(tiny), cfg, 0, EncoderOptions(body=str(root / "body"), init=str(root / "body"))
        )
    # A run made on another body (here: one whose perception had a head fewer, and one more
    # weight) starts the encoder all the same: --init reads the learner's own weights, the
    # body comes from --body.
    ckpt = torch.load(root / "encoder" / "best.pt", weights_only=False)
    body_keys = [k for k in ckpt["model"] if k.startswith("body.perception.goal_kind")]
    assert body_keys
    for k in body_keys:
        del ckpt["model"][k]
    ckpt["model"]["body.perception.an_old_head"] = torch.zeros(3)
    torch.save(ckpt, tmp_path / "other_body.pt")
    task = EncoderTrainable(
        PrimitiveDataset(tiny),
        cfg,
        0,
        EncoderOptions(body=str(root / "body"), frames=2, init=str(tmp_path / "other_body.pt")),
    )
    for k, v in earlier.encoder.state_dict().items():
        torch.testing.assert_close(task.model.encoder.state_dict()[k], v, rtol=0, atol=0)
    body = load_learner(root / "body")[0]
    for k, v in body.state_dict().items():
        torch.testing.assert_close(task.model.body.state_dict()[k], v, rtol=0, atol=0)


def test_permuting_colours_moves_the_frames_channels_and_the_descriptors_colours_alike():
    from ohil.train.encoder import COLOUR_ENTRIES, EncoderOptions, permute_colours

    rng = np.random.default_rng(0)
    descriptor = rng.random((8, 17)).astype(np.float32)
    demo = np.zeros((8, 4, 6, 6, 3), np.float32)
    demo[:] = descriptor[:, None, None, None, 0:3]  # frames of the object's mean colour
    batch = {"demo": demo, "descriptor": descriptor, "image": np.ones((8, 2, 6, 6, 3))}
    out = permute_colours(batch, np.random.default_rng(1))
    np.testing.assert_allclose(out["demo"][:, 0, 0, 0], out["descriptor"][:, 0:3])
    assert not np.allclose(out["descriptor"][:, 0:3], descriptor[:, 0:3])  # some pair was permuted
    np.testing.assert_array_equal(out["descriptor"][:, 6:10], descriptor[:, 6:10])  # shape, size: untouched
    np.testing.assert_array_equal(out["descriptor"][:, 16], descriptor[:, 16])
    for a, b in COLOUR_ENTRIES:  # each triple is a permutation of its own entries
        np.testing.assert_allclose(np.sort(out["descriptor"][:, a:b], 1), np.sort(descriptor[:, a:b], 1))
    assert out["image"] is batch["image"] and batch["demo"] is demo and np.all(batch["descriptor"] == descriptor)
    with pytest.raises(UserError, match="--perception-weight 0"):
        EncoderOptions(permute_colours=True)
