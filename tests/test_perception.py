"""Perceive, then act: the camera model, the heat-map labels, the perception's training and
the told rung's contract (it reads the descriptor and nothing else)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ohil.config import BCConfig
from ohil.data.dataset import PrimitiveDataset
from ohil.learners import load_learner
from ohil.learners.conditioned import task_descriptor
from ohil.models.perception import Perception, PerceptionConfig, heatmap_targets, soft_argmax_pixels
from ohil.sim.camera import camera_model


def test_camera_projects_objects_onto_their_pixels(sim):
    """The pinhole model from MuJoCo's camera lands on each object's segmentation centroid."""
    env = sim.make("pick-place", image_size=(64, 64))
    cam = camera_model("far")
    gaps = []
    for seed in range(3):
        env.reset(seed=seed)
        seg = env.segmentation((64, 64), hide_embodiment=True)
        for i in range(len(env.task.objects)):
            if i in env.task.preplaced:
                continue
            rows, cols = np.nonzero(seg == env.object_geom(i))
            uv = cam.project(env.object_pos(i), (64, 64))
            gaps.append(np.abs(uv - [cols.mean() + 0.5, rows.mean() + 0.5]).max())
    env.close()
    assert len(gaps) >= 6 and np.median(gaps) < 0.5 and max(gaps) < 1.5


def test_back_projection_inverts_projection_in_numpy_and_torch():
    cam = camera_model("far")
    pts = np.array([[0.1, 0.6, 0.02], [-0.2, 0.75, 0.0], [0.0, 0.5, 0.05]])
    uv = cam.project(pts, (64, 64))
    np.testing.assert_allclose(cam.back_project(uv, (64, 64), pts[:, 2]), pts, atol=1e-9)
    net = Perception(PerceptionConfig(camera=cam.to_dict()))
    t = torch.tensor(pts, dtype=torch.float32)
    np.testing.assert_allclose(net.project(t).numpy(), uv, atol=1e-3)
    np.testing.assert_allclose(net.back_project(net.project(t), t[:, 2]).numpy(), pts, atol=1e-4)


def test_heatmap_labels_peak_at_the_projected_point():
    uv = torch.tensor([[[10.3, 40.7], [50.0, 20.5], [31.9, 31.9]]])
    target = heatmap_targets(uv, (64, 64), (32, 32), sigma=1.0)
    assert target.shape == (1, 3, 32, 32)
    torch.testing.assert_close(target.flatten(2).sum(-1), torch.ones(1, 3))
    back = soft_argmax_pixels(torch.log(target + 1e-30), (64, 64))
    torch.testing.assert_close(back, uv, atol=0.05, rtol=0)


def test_perception_fits_a_batch(tiny):
    """Heat maps and positions are learnable: the loss on a fixed batch halves."""
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable, tensors

    task = PerceptionTrainable(
        PrimitiveDataset(tiny), BCConfig(steps=1, batch_size=32, shift=0), 0, PerceptionOptions()
    )
    batch = task.train_frames.take(np.arange(0, len(task.train_frames), max(1, len(task.train_frames) // 32)))
    opt = torch.optim.Adam(task.model.parameters(), lr=3e-3)
    images, states, desc, privileged, _ = tensors(batch)
    first = None
    for _ in range(60):
        loss, parts = task.model.perception.loss(images, states, desc, privileged)
        first = first or parts
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert parts["heatmap_ce"] < 0.7 * first["heatmap_ce"]
    assert parts["position_mse_dm"] < 0.5 * first["position_mse_dm"]


def test_told_learners_take_the_descriptor_not_the_spec(tiny, tmp_path):
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    task = PerceptionTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=8, shift=0), 0, PerceptionOptions())
    train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "run")
    learner, _ = load_learner(tmp_path / "run")
    assert learner.kind == "perception" and learner.reads == {"task"}
    from ohil import sim

    spec = sim.ENVS["pick-place"](np.random.default_rng(0), "validation")
    with pytest.raises(ValueError, match="task_descriptor"):
        learner.adapt_to(None, spec)
    params = learner.adapt_to(None, task_descriptor(spec))
    a = learner.act(params, torch.rand(2, 3, 32, 32), torch.rand(2, 4))
    assert a.shape == (2, 4) and torch.all(a.abs() <= 1)


def test_poisoned_privileged_state_and_spec_leave_the_actions_alone(tiny, tmp_path, monkeypatch):
    """The evaluator hands the told rung the descriptor alone: garbage in the privileged state
    and in every spec field the descriptor does not read changes none of its actions."""
    from ohil.evaluate import primitives as P
    from ohil.learners.perception import PerceiveActPolicy
    from ohil.sim.env import TabletopEnv
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    task = PerceptionTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=8, shift=0), 0, PerceptionOptions())
    train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "run")
    seen: list[np.ndarray] = []
    explain = PerceiveActPolicy.explain

    def recording(self, params, image, state):
        out = explain(self, params, image, state)
        seen.append(out["action"].numpy().copy())
        return out

    monkeypatch.setattr(PerceiveActPolicy, "explain", recording)

    def run():
        seen.clear()
        P._worker_init(tmp_path / "run", "pick-place", "validation", 1)
        P.evaluate_task(P._WORKER, 0, 0, 1, None, 0)
        return np.concatenate(seen)

    clean = run()
    rng = np.random.default_rng(1)
    monkeypatch.setattr(
        TabletopEnv, "privileged_state", lambda self, k=None, release=False: rng.normal(size=8).astype(np.float32) * 9
    )
    np.testing.assert_array_equal(run(), clean)


@pytest.mark.parametrize("held", [True, False])
def test_a_primitive_success_must_hold_for_the_settle_steps(tiny, tmp_path, monkeypatch, held):
    """An object left on a rim counts as inside for a step and then falls out: the trial
    goes on for the settle steps after the first success and counts only if it still holds
    (with 0 settle steps, the first success ends it, as before)."""
    from ohil.evaluate import primitives as P
    from ohil.sim.env import TabletopEnv
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    task = PerceptionTrainable(PrimitiveDataset(tiny), BCConfig(steps=1, batch_size=8, shift=0), 0, PerceptionOptions())
    train(task, LoopConfig(steps=1, eval_every=1), tmp_path / "run")
    step, begin = TabletopEnv.step, P.begin_episode
    count = {"n": None}  # steps of the rollout (None: the experts' demos, left alone)

    def flicker(self, action, **kw):  # done at step 3 (and after it only if ``held``)
        obs, reward, terminated, truncated, info = step(self, action, **kw)
        if count["n"] is None:
            return obs, reward, terminated, truncated, info
        count["n"] += 1
        return obs, reward, terminated, truncated, {**info, "success": count["n"] == 3 or (held and count["n"] > 3)}

    def rollout_begins(learner, params):
        count["n"] = 0
        return begin(learner, params)

    monkeypatch.setattr(TabletopEnv, "step", flicker)
    monkeypatch.setattr(P, "begin_episode", rollout_begins)
    P._worker_init(tmp_path / "run", "pick-place", "validation", 1)
    for settle in (0, 5):
        count["n"] = None
        trial = P.evaluate_task(P._WORKER, 0, 0, 1, None, 0, settle=settle)["results"]["robot"][0]
        assert trial["done_at"] == 3 and trial["steps"] == 3 + settle
        assert trial["success"] == (held or settle == 0)
        assert trial["lost_after_done"] == (not held and settle > 0)


def test_the_descriptor_reads_only_the_target_and_receptacle_appearance(sim):
    """Garbage in every other field of the spec (the distractors, the other receptacles'
    textures, what is pre-placed, where the gripper starts, the name) leaves it unchanged."""
    from ohil.sim.tasks import sample_object

    rng = np.random.default_rng(4)
    for name in ("pick-place", "push"):
        spec = sim.ENVS[name](rng, "test")
        p = spec.primitives[0]
        objects = tuple(
            o if i == p.obj else sample_object(rng, int(rng.integers(0, 6000))) for i, o in enumerate(spec.objects)
        )
        slot = {"bin": 0, "container0": 1, "container1": 2}[p.receptacle]
        textures = tuple(t if k == slot else int(rng.integers(0, 6000)) for k, t in enumerate(spec.receptacle_textures))
        junk = dataclasses.replace(
            spec, objects=objects, receptacle_textures=textures, preplaced=(), preplaced_in=None, start_above=None,
            name="junk",
        )  # fmt: skip
        np.testing.assert_array_equal(task_descriptor(junk), task_descriptor(spec))


def test_local_soft_argmax_is_not_pulled_toward_a_distractor():
    from ohil.models.perception import local_soft_argmax_pixels

    uv = torch.tensor([[[20.0, 30.0]]])
    maps = heatmap_targets(uv, (64, 64), (32, 32), sigma=1.0)
    maps = maps + 0.3 * heatmap_targets(torch.tensor([[[55.0, 8.0]]]), (64, 64), (32, 32), sigma=1.0)
    logits = torch.log(maps + 1e-30)
    pulled = soft_argmax_pixels(logits, (64, 64))
    local = local_soft_argmax_pixels(logits, (64, 64), window=3)
    assert (pulled - uv).abs().max() > 5
    torch.testing.assert_close(local, uv, atol=0.1, rtol=0)


def test_colour_augmentation_keeps_image_and_descriptor_in_agreement():
    from ohil.train.perception import COLOUR_SLOTS, colour_augment

    rng = np.random.default_rng(0)
    colours = rng.uniform(40, 200, (16, 3))
    images = np.broadcast_to(colours[:, None, None, :], (16, 8, 8, 3)).round().astype(np.uint8)
    desc = np.zeros((16, 17), np.float32)
    for s in COLOUR_SLOTS[::2]:  # the colour means
        desc[:, s] = images[:, 0, 0] / 255.0
    aug, aug_desc = colour_augment(images, desc, rng)
    assert not np.array_equal(aug, images)
    for s in COLOUR_SLOTS[::2]:
        np.testing.assert_allclose(aug_desc[:, s], aug[:, 0, 0] / 255.0, atol=2 / 255)


def test_cosine_schedule_falls_to_zero_and_resumes_where_it_was():
    from ohil.train.loop import LoopConfig

    loop = LoopConfig(steps=100, lr=1e-3, lr_schedule="cosine")
    assert loop.lr_at(0) == pytest.approx(1e-3) and loop.lr_at(50) == pytest.approx(5e-4)
    assert loop.lr_at(100) == pytest.approx(0.0, abs=1e-12)
    assert LoopConfig(steps=100, lr=1e-3).lr_at(70) == 1e-3
    with pytest.raises(ValueError, match="schedule"):
        LoopConfig(lr_schedule="step")


def test_a_push_estimate_holds_no_object_as_the_privileged_state_does():
    """The controller was trained on privileged states whose object is zeros on a push."""
    net = Perception(PerceptionConfig(camera=camera_model("far").to_dict()))
    context = torch.rand(2, 17)
    context[:, 16] = torch.tensor([1.0, 0.0])
    est = net(torch.rand(2, 3, 64, 64), torch.rand(2, 4), context)["estimate"]
    assert torch.all(est[0, :3] == 0) and torch.all(est[1, :3] != 0) and est[0, 7] == 1 and est[1, 7] == 0


def test_crops_sample_the_pixels_around_their_centre():
    """A crop of an image whose values are its pixel coordinates holds the coordinates of
    the crop pixels' centres: the second look reads where it was told to."""
    from ohil.models.perception import crop

    u = torch.arange(64.0) + 0.5
    image = torch.stack([u.view(1, 64).expand(64, 64), u.view(64, 1).expand(64, 64)])[None] / 64  # (1, 2, 64, 64)
    centres = torch.tensor([[[20.0, 30.0], [41.5, 12.25]]])
    crops = crop(image, centres, half=4.0, side=16) * 64  # (2, 2, 16, 16)
    offsets = (torch.arange(16.0) + 0.5) / 2 - 4
    for k in range(2):
        torch.testing.assert_close(crops[k, 0, 0], centres[0, k, 0] + offsets, atol=1e-4, rtol=0)
        torch.testing.assert_close(crops[k, 1, :, 0], centres[0, k, 1] + offsets, atol=1e-4, rtol=0)
    # several images with several crops each, image-major: each crop is its image's own
    torch.manual_seed(0)
    images, centres = torch.rand(2, 3, 32, 32), torch.rand(2, 3, 2) * 32
    crops = crop(images, centres, half=5.0, side=10)
    for n in range(2):
        for k in range(3):
            torch.testing.assert_close(
                crops[n * 3 + k], crop(images[n : n + 1], centres[n : n + 1, k : k + 1], 5.0, 10)[0]
            )


def test_the_second_look_maps_its_crop_labels_back_to_the_true_point():
    """Crop labels built as the loss builds them, read back as the forward pass reads them,
    land on the true image position: label and estimate agree on the crop's frame."""
    config = PerceptionConfig(camera=camera_model("far").to_dict(), refine=6)
    true_uv = torch.tensor([[[20.3, 33.9], [40.0, 12.6], [31.0, 31.0]]])
    centres = true_uv + torch.tensor([[[1.7, -2.2], [-3.0, 0.4], [0.0, 0.0]]])
    local = true_uv - (centres - config.refine)
    side = config.crop_size
    labels = heatmap_targets(local, (2 * config.refine,) * 2, (side, side), config.sigma)
    back = centres - config.refine + soft_argmax_pixels(torch.log(labels + 1e-30), (2 * config.refine,) * 2)
    torch.testing.assert_close(back, true_uv, atol=0.05, rtol=0)


def test_a_second_look_fits_a_batch_and_starts_from_a_first_look_run(tiny, tmp_path):
    """The crop heat maps learn (their loss on a fixed batch falls), and ``--init`` from a run
    without a second look keeps its weights and starts only the new part fresh."""
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable, tensors

    cfg = BCConfig(steps=2, batch_size=16, shift=0)
    first = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions())
    train(first, LoopConfig(steps=2, lr=1e-3, eval_every=2), tmp_path / "first")
    task = PerceptionTrainable(
        PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(refine=6, init=str(tmp_path / "first"))
    )
    assert task.init_source["new_parameters"] == ["refiner"]
    loaded = torch.load(tmp_path / "first" / "last.pt", weights_only=False)["model"]
    torch.testing.assert_close(task.model.state_dict()["perception.heads.weight"], loaded["perception.heads.weight"])
    batch = task.sample_batch(0)
    assert batch["jitter"].shape == (16, 3, 2)
    images, states, desc, privileged, _ = tensors(batch)
    jitter = torch.as_tensor(batch["jitter"])
    opt = torch.optim.Adam(task.model.parameters(), lr=3e-3)
    start = None
    for _ in range(80):
        loss, parts = task.model.perception.loss(images, states, desc, privileged, jitter=jitter)
        start = start or parts
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert start["crop_inside"] > 0  # some labels in the crops from the start
    assert parts["crop_inside"] > 0.5  # the first look learns to put the crops on the points
    assert parts["crop_ce"] < 0.7 * start["crop_ce"]


def test_a_second_look_is_evaluated_and_drawn(tiny, tmp_path):
    """A perception with a second look runs through `evaluate primitives`: its trials score
    the refined estimate and its GIF draws the crop."""
    from ohil.evaluate.primitives import evaluate_primitives
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    train(PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(refine=4, refine_points=2)),
          LoopConfig(steps=2, eval_every=2), tmp_path / "run")  # fmt: skip
    result = evaluate_primitives(tmp_path / "run", "pick-place", 1, 1, videos=1, video_dir=tmp_path / "videos")
    assert result["rows"]["robot"]["perception"]["receptacle"]["episodes"] == 1
    assert (tmp_path / "videos" / "pick-place_task00_robot_perception.gif").stat().st_size > 0
    # Which file was evaluated, should a later stage replace it under the same name.
    assert result["checkpoint_sha256"] == hashlib.sha256((tmp_path / "run" / "best.pt").read_bytes()).hexdigest()


def test_every_bc_command_runs_the_schedule_it_is_given(tiny, tmp_path):
    """`--lr-schedule` reaches the loop of `train oracle` as it does `train conditioned`'s."""
    import json

    from ohil.train.bc import train_bc_run

    train_bc_run("oracle", tiny, tmp_path / "run", "tiny", {"lr_schedule": "cosine", "steps": 2})
    assert json.loads((tmp_path / "run" / "config.json").read_text())["loop"]["lr_schedule"] == "cosine"


def test_a_held_point_keeps_the_episodes_first_estimate_and_only_its_own_columns():
    from ohil.learners.perception import hold_estimate

    push = torch.tensor([[0.0, 0.0, 0.0, 0.5, 0.1, 0.36, 0.1, 1.0]])
    memory: dict = {}
    assert torch.equal(hold_estimate(push, memory, ("goal",)), push)
    later = push + torch.tensor([[0.0, 0.0, 0.0, -0.05, 0.02, 0.3, -0.2, 0.0]])
    held = hold_estimate(later, memory, ("goal",))
    assert torch.equal(held[:, 5:7], push[:, 5:7])  # the goal: from the first frame
    assert torch.equal(held[:, 3:5], later[:, 3:5])  # the pushed receptacle moves: read every frame
    assert torch.equal(hold_estimate(later, {}, ()), later)
    pick = torch.tensor([[0.6, 0.0, 0.02, 0.5, 0.1, 0.5, 0.1, 0.0]])
    memory = {}
    hold_estimate(pick, memory, ("goal", "receptacle"))
    moved = pick + 0.1 * torch.ones(1, 8) * torch.tensor([[1, 1, 1, 1, 1, 1, 1, 0.0]])
    held = hold_estimate(moved, memory, ("goal", "receptacle"))
    assert torch.equal(held[:, 3:7], pick[:, 3:7]) and torch.equal(held[:, :3], moved[:, :3])
    assert torch.equal(hold_estimate(moved, {"first": pick}, ("goal",)), moved)  # a pick's goal is its receptacle


def test_a_point_held_from_several_frames_is_their_median():
    """``hold_frames`` K: the held columns are the per-coordinate median of the first K
    estimates (one bad first frame out of three is outvoted), updated while they come in and
    fixed afterwards; K = 1 is the first frame alone. A count below 1 is refused."""
    from ohil.errors import UserError
    from ohil.learners.perception import check_hold_frames, hold_estimate

    good = torch.tensor([[0.0, 0.0, 0.0, 0.1, 0.8, 0.0, 0.8, 1.0]])
    bad = good + torch.tensor([[0.0, 0.0, 0.0, -0.19, -0.13, -0.19, -0.13, 0.0]])  # the other container
    memory: dict = {}
    out = hold_estimate(bad, memory, ("goal",), frames=3)
    assert torch.equal(out[:, 5:7], bad[:, 5:7]) and memory["filling"]
    hold_estimate(good, memory, ("goal",), frames=3)
    out = hold_estimate(good + 0.001, memory, ("goal",), frames=3)
    assert not memory["filling"]
    torch.testing.assert_close(out[:, 5:7], good[:, 5:7])  # the median of bad, good, good + 1 mm
    later = hold_estimate(bad, memory, ("goal",), frames=3)
    torch.testing.assert_close(later[:, 5:7], good[:, 5:7])  # fixed once the K frames are in
    assert torch.equal(later[:, 3:5], bad[:, 3:5])  # the receptacle: read every frame
    one: dict = {}
    hold_estimate(bad, one, ("goal",), frames=1)
    assert torch.equal(hold_estimate(good, one, ("goal",), frames=1)[:, 5:7], bad[:, 5:7])
    with pytest.raises(UserError, match="hold-frames"):
        check_hold_frames(0)


def test_a_push_margin_moves_the_goal_on_along_the_push_only():
    """``push_past``: a push's goal moves ``cm`` further from where the receptacle was first
    estimated (the direction fixed by the episode's first call, the receptacle read every
    frame otherwise); a pick's estimate, a zero margin and a goal the first call's goal-kind
    logit calls a bin's marker are left as they are; a negative margin is refused."""
    from ohil.errors import UserError
    from ohil.learners.perception import check_push_margin, push_past

    # a container at x 0.1 pushed 10 cm toward -x, its goal at x 0.0
    push = torch.tensor([[0.0, 0.0, 0.0, 0.1, 0.7, 0.0, 0.7, 1.0]])
    memory: dict = {}
    out = push_past(push, memory, 3.0)
    torch.testing.assert_close(out[:, 5:7], torch.tensor([[-0.03, 0.7]]))
    assert torch.equal(out[:, :5], push[:, :5]) and torch.equal(push[:, 5:7], torch.tensor([[0.0, 0.7]]))
    moved = push.clone()
    moved[:, 3] = 0.02  # the receptacle pushed on: the direction is still from where it started
    torch.testing.assert_close(push_past(moved, memory, 3.0)[:, 5:7], torch.tensor([[-0.03, 0.7]]))
    diagonal = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.7, 0.06, 0.78, 1.0]])  # a bin pushed 10 cm on a slant
    torch.testing.assert_close(push_past(diagonal, {}, 5.0)[:, 5:7], torch.tensor([[0.09, 0.82]]))
    pick = torch.tensor([[0.1, 0.5, 0.02, 0.1, 0.7, 0.1, 0.7, 0.0]])
    assert torch.equal(push_past(pick, {}, 3.0), pick)
    assert torch.equal(push_past(push, {}, 0.0), push)
    bin_push: dict = {}  # the goal-kind head says a marker (logit < 0): the goal stays, all episode
    assert torch.equal(push_past(push, bin_push, 3.0, torch.tensor([-2.0])), push)
    assert torch.equal(push_past(push, bin_push, 3.0, torch.tensor([2.0])), push)
    displaced = push_past(push, {}, 3.0, torch.tensor([2.0]))
    torch.testing.assert_close(displaced[:, 5:7], torch.tensor([[-0.03, 0.7]]))
    with pytest.raises(UserError, match="push-margin"):
        check_push_margin(-1)


def test_the_lead_sweep_and_the_push_margin_share_the_direction_of_the_push():
    """``scripts/offset_curve.py --lead-cm`` moves the receptacle along the direction that
    ``push_past`` moves the goal (receptacle to goal), so a lead of L cm and a margin of L cm
    cancel in the receptacle-to-goal vector the controller reads; a pick has no direction."""
    import importlib.util

    from ohil.learners.perception import push_past

    spec = importlib.util.spec_from_file_location("offset_curve", Path(__file__).parents[1] / "scripts/offset_curve.py")
    curve = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(curve)
    push = np.array([0, 0, 0, 0.02, 0.7, 0.08, 0.62, 1.0], np.float32)
    along = curve.push_direction(push)
    np.testing.assert_allclose(along, np.array([0.6, -0.8]), atol=1e-6)
    led = push.copy()
    led[3:5] += along * 0.02
    memory: dict = {}
    push_past(torch.as_tensor(push)[None], memory, 2.0)  # the episode's first frame: where the push starts
    moved = push_past(torch.as_tensor(led)[None], memory, 2.0)[0].numpy()
    np.testing.assert_allclose(moved[5:7] - moved[3:5], push[5:7] - push[3:5], atol=1e-6)
    assert not curve.push_direction(np.r_[push[:7], 0.0]).any()


def test_holding_is_per_episode_and_set_by_the_evaluation(tiny, tmp_path):
    """Each rollout gets a fresh memory (`begin_episode`), so a held goal never leaks from one
    trial to the next; `--hold` reaches the learner and the result records it; an unknown
    name is refused with the names it takes."""
    from ohil.errors import UserError
    from ohil.evaluate import primitives as P
    from ohil.learners import begin_episode
    from ohil.learners.perception import MEMORY
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    task = PerceptionTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=8, shift=0), 0, PerceptionOptions())
    train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "run")
    learner, _ = load_learner(tmp_path / "run")
    assert learner.hold == ()
    with pytest.raises(UserError, match="receptacle"):
        learner.hold = ("target",)
    from ohil import sim

    params = learner.adapt_to(None, task_descriptor(sim.ENVS["push"](np.random.default_rng(0), "validation")))
    learner.hold = ("goal",)
    a, b = begin_episode(learner, params), begin_episode(learner, params)
    assert a[MEMORY] is not b[MEMORY] and MEMORY not in params
    images, states = torch.rand(3, 3, 32, 32), torch.rand(3, 4)
    first = learner.explain(a, images[:1], states[:1])["estimate"]
    later = learner.explain(a, images[2:], states[2:])["estimate"]
    assert torch.equal(later[:, 5:7], first[:, 5:7])
    fresh = learner.explain(b, images[2:], states[2:])["estimate"]  # the first frame of its own episode
    unheld = learner.explain(params, images[2:], states[2:])["estimate"]  # (its first convs rounded apart)
    torch.testing.assert_close(fresh, unheld, rtol=1e-5, atol=1e-6)
    result = P.evaluate_primitives(tmp_path / "run", "push", 1, 1, videos=0, split="validation", hold=["goal"])
    assert result["hold"] == ["goal"] and result["hold_frames"] == 1
    learner.hold_frames = 3  # the scene heads run until the held frames are in
    c = begin_episode(learner, params)
    for k in range(3):
        assert not learner._scene_held(c[MEMORY])
        learner.explain(c, images[k : k + 1], states[k : k + 1])
    assert learner._scene_held(c[MEMORY])
    result = P.evaluate_primitives(
        tmp_path / "run", "push", 1, 1, videos=0, split="validation", hold=["goal"], hold_frames=3
    )
    assert result["hold_frames"] == 3
    with pytest.raises(UserError, match="holds nothing"):
        P._worker_init(_oracle_run(tiny, tmp_path), "push", "validation", 1, envs=False, body={"hold": ["goal"]})
    with pytest.raises(UserError, match="hold-frames"):
        P._worker_init(tmp_path / "oracle", "push", "validation", 1, envs=False, body={"hold_frames": 2})
    with pytest.raises(UserError, match="push-margin"):
        P._worker_init(tmp_path / "oracle", "push", "validation", 1, envs=False, body={"push_margin_cm": 3.0})
    assert "push_margin_cm" not in result  # 0 (the default) is not recorded
    as_estimated = learner.explain(begin_episode(learner, params), images[:1], states[:1])["estimate"]
    batched = learner.explain(params, images, states)["estimate"]
    learner.push_margin_cm = 3.0  # a rollout's goal: moved on past the held one
    moved = learner.explain(begin_episode(learner, params), images[:1], states[:1])["estimate"]
    along = as_estimated[:, 5:7] - as_estimated[:, 3:5]
    torch.testing.assert_close(moved[:, 5:7] - as_estimated[:, 5:7], 0.03 * along / along.norm())
    assert torch.equal(moved[:, :5], as_estimated[:, :5])
    assert torch.equal(learner.explain(params, images, states)["estimate"], batched)  # no episode: no margin
    result = P.evaluate_primitives(
        tmp_path / "run", "push", 1, 1, videos=0, split="validation", hold=["goal"], push_margin=3.0
    )
    assert result["push_margin_cm"] == 3.0


def _oracle_run(tiny, tmp_path):
    from ohil.train.bc import OracleTrainable
    from ohil.train.loop import LoopConfig, train

    train(OracleTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=8, shift=0), 0),
          LoopConfig(steps=2, eval_every=2), tmp_path / "oracle")  # fmt: skip
    return tmp_path / "oracle"


def test_evaluate_swaps_in_an_oracle_controller_and_records_it(tiny, tmp_path):
    """`ohil evaluate primitives --controller ORACLE`: the body acts with ORACLE's controller
    (its actions are ORACLE's on the same estimates); a learner with no body is refused."""
    from ohil.errors import UserError
    from ohil.evaluate.primitives import swap_controller
    from ohil.train.bc import OracleTrainable
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    train(PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions()),
          LoopConfig(steps=2, eval_every=2), tmp_path / "perc")  # fmt: skip
    oracle_path = _oracle_run(tiny, tmp_path)
    learner, _ = load_learner(tmp_path / "perc")
    oracle, _ = load_learner(oracle_path)
    images, states = torch.rand(3, 3, *learner.image_size), torch.rand(3, 4)
    params = learner.adapt_to(None, torch.rand(17))
    before = learner.explain(params, images, states)
    source = swap_controller(learner, oracle_path)
    after = learner.explain(params, images, states)
    torch.testing.assert_close(after["estimate"], before["estimate"])
    torch.testing.assert_close(after["action"], oracle.act({}, None, states, before["estimate"]))
    assert not torch.allclose(after["action"], before["action"])
    assert source["step"] == 2 and len(source["sha256"]) == 64
    second = tmp_path / "second"
    train(OracleTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=8, shift=0), 1),
          LoopConfig(steps=2, eval_every=2, seed=1), second)  # fmt: skip
    other, _ = load_learner(second)
    both = swap_controller(learner, f"{oracle_path},{second}")
    with torch.no_grad():  # the mean of the members' actions, then clamped
        mean = (oracle(states, before["estimate"]) + other(states, before["estimate"])) / 2
    torch.testing.assert_close(learner.explain(params, images, states)["action"], mean.clamp(-1, 1))
    assert [m["step"] for m in both["ensemble"]] == [2, 2]
    with pytest.raises(UserError, match="no controller"):
        swap_controller(oracle, oracle_path)
    swap_controller(learner, tmp_path / "perc")  # a perceive-then-act run lends its controller
    torch.testing.assert_close(learner.explain(params, images, states)["action"], before["action"])
    release = tmp_path / "release"  # a controller that reads release points, on a body that gives centres
    train(OracleTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=8, shift=0), 0, release_point=True),
          LoopConfig(steps=2, eval_every=2), release)  # fmt: skip
    with pytest.raises(UserError, match="--release-point"):
        swap_controller(learner, release)
    from ohil.evaluate.primitives import evaluate_primitives

    with pytest.raises(UserError, match="--release-point"):  # in one line, before any worker starts
        evaluate_primitives(tmp_path / "perc", "pick-place", 1, 1, workers=2, controller=str(release))


def test_a_push_goal_trains_only_on_the_frames_before_the_receptacle_moves(tiny):
    """`Frames.still` marks a push demo's frames until its receptacle leaves where it stood
    (every pick frame is still); with `--goal-frames still` the goal's heat map and position
    teach nothing on the other frames."""
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable, tensors

    task = PerceptionTrainable(PrimitiveDataset(tiny), BCConfig(steps=1, batch_size=8, shift=0), 0, PerceptionOptions())
    frames = task.train_frames
    a = frames.arrays
    push = a["privileged"][:, 7] > 0.5
    assert push.any() and a["still"][~push].all()
    moved = push & ~a["still"]
    assert moved.any() and a["still"][push].any()
    first = np.r_[True, a["demo"][1:] != a["demo"][:-1]]
    assert a["still"][first].all()

    net = task.model.perception
    idx = np.r_[np.nonzero(push & a["still"])[0][:4], np.nonzero(moved)[0][:4]]
    batch = frames.take(idx)
    images, states, desc, privileged, _ = tensors(batch)
    still = torch.as_tensor(batch["still"])
    out = net(images, states, desc)
    loss, _ = net.loss_of(out, desc, privileged, goal_mask=still)
    logits_grad, est_grad = torch.autograd.grad(loss, [out["logits"], out["estimate"]])
    assert logits_grad[still, 2].abs().sum() > 0 and est_grad[still, 5:7].abs().sum() > 0
    assert torch.all(logits_grad[~still, 2] == 0) and torch.all(est_grad[~still, 5:7] == 0)
    assert est_grad[~still, 3:5].abs().sum() > 0  # the pushed receptacle itself: every frame


def test_push_share_sets_each_batchs_share_of_push_frames(tiny):
    from ohil.errors import UserError
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=20, shift=0)
    task = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(push_share=0.5))
    batch = task.sample_batch(0)
    assert (batch["privileged"][:, 7] > 0.5).sum() == 10
    with pytest.raises(UserError, match="push_share"):
        PerceptionOptions(push_share=1.0)


def test_an_init_that_does_not_fit_is_refused_with_the_flag_to_change(tiny, tmp_path):
    from ohil.checkpoints import CheckpointError
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    train(PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(filters=8)),
          LoopConfig(steps=2, eval_every=2), tmp_path / "narrow")  # fmt: skip
    with pytest.raises(CheckpointError, match="--filters"):
        PerceptionTrainable(
            PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(filters=16, init=str(tmp_path / "narrow"))
        )


def test_init_and_controller_take_the_perception_from_one_and_the_controller_from_the_other(tiny, tmp_path):
    """`--init RUN --controller ORACLE`: the perception's weights are RUN's, the controller's
    (and its config: here a grip clock the run's controller lacks) are ORACLE's."""
    from ohil.train.bc import OracleTrainable
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    train(PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions()),
          LoopConfig(steps=2, eval_every=2), tmp_path / "first")  # fmt: skip
    oracle = OracleTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=16, eval_every=2), 0, clock=12)
    train(oracle, LoopConfig(steps=2, eval_every=2), tmp_path / "clock")
    task = PerceptionTrainable(
        PrimitiveDataset(tiny), cfg, 1,
        PerceptionOptions(init=str(tmp_path / "first"), controller=str(tmp_path / "clock")),
    )  # fmt: skip
    first, _ = load_learner(tmp_path / "first")
    clock, _ = load_learner(tmp_path / "clock")
    for k, v in first.perception.state_dict().items():
        torch.testing.assert_close(task.model.perception.state_dict()[k], v)
    for k, v in clock.state_dict().items():
        torch.testing.assert_close(task.model.controller.state_dict()[k], v)
    assert task.model.controller.config.clock == 12 and task.init_source["new_parameters"] == []
    loss, _ = task.loss(task.model, task.sample_batch(0))
    assert torch.isfinite(loss)


def test_freeze_perception_trains_the_controller_alone(tiny, tmp_path):
    """`--freeze-perception`: the --init perception's weights stay, the controller's move; it
    needs --init and a controller mode that trains."""
    from ohil.errors import UserError
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    train(PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions()),
          LoopConfig(steps=2, eval_every=2), tmp_path / "first")  # fmt: skip
    opts = PerceptionOptions(
        init=str(tmp_path / "first"), controller_mode="estimates", controller_start=0.0, freeze_perception=True
    )
    train(PerceptionTrainable(PrimitiveDataset(tiny), BCConfig(steps=3, batch_size=8, shift=0), 1, opts),
          LoopConfig(steps=3, eval_every=3, lr=1e-2), tmp_path / "ctrl")  # fmt: skip
    first, _ = load_learner(tmp_path / "first")
    ctrl, _ = load_learner(tmp_path / "ctrl")
    for k, v in first.perception.state_dict().items():
        torch.testing.assert_close(ctrl.perception.state_dict()[k], v)
    assert any(not torch.equal(v, ctrl.controller.state_dict()[k]) for k, v in first.controller.state_dict().items())
    with pytest.raises(UserError, match="--freeze-perception"):
        PerceptionOptions(freeze_perception=True, controller_mode="estimates")
    with pytest.raises(UserError, match="--freeze-perception"):
        PerceptionOptions(init="runs/x", freeze_perception=True)


def test_a_frozen_controller_comes_from_controller_or_from_the_init_run():
    from ohil.errors import UserError
    from ohil.train.perception import PerceptionOptions

    assert PerceptionOptions(init="runs/x").controller_mode == "frozen"
    assert PerceptionOptions().controller_mode == "privileged"
    with pytest.raises(UserError, match="--init"):
        PerceptionOptions(controller_mode="frozen")
    with pytest.raises(UserError, match="goal-frames"):
        PerceptionOptions(goal_frames="late")


def test_a_displaced_goal_is_the_receptacle_plus_an_offset_and_a_marker_the_goal_maps():
    """With `displaced_goal`, a container push's goal is the receptacle's estimate plus the
    learned offset, a marker's (the bin's) is the goal map's as before, and a pick's goal is
    never moved (the gate needs the context's push flag); the kind head learns from labels."""

    torch.manual_seed(0)
    cam = camera_model("far").to_dict()
    plain = Perception(PerceptionConfig(camera=cam))
    net = Perception(PerceptionConfig(camera=cam, displaced_goal=True))
    assert not set(plain.state_dict()) - set(net.state_dict())
    net.load_state_dict(plain.state_dict(), strict=False)  # what --init does: the new head starts fresh
    with torch.no_grad():
        net.goal_offset.copy_(torch.tensor([-0.1, 0.025]))  # metres
    images, states = torch.rand(4, 3, 64, 64), torch.rand(4, 4)
    desc = torch.rand(4, 17)
    desc[:, 16] = torch.tensor([1.0, 1.0, 0.0, 0.0])  # two pushes, two picks
    displaced = torch.tensor([True, False, True, False])
    with torch.no_grad():
        ref = plain(images, states, desc)["estimate"]
        est = net(images, states, desc, displaced=displaced)["estimate"]
    torch.testing.assert_close(est[:, :5], ref[:, :5])
    torch.testing.assert_close(est[0, 5:7], ref[0, 3:5] + torch.tensor([-0.1, 0.025]))
    torch.testing.assert_close(est[1:, 5:7], ref[1:, 5:7])  # a marker, and picks (even one labelled displaced)

    privileged = torch.zeros(4, 8)
    privileged[:, 7] = desc[:, 16]
    _, unlabelled = net.loss_of(net(images, states, desc), desc, privileged)  # a frozen body, scored
    assert "goal_kind_ce" not in unlabelled
    kind = [p for n, p in net.named_parameters() if n.startswith("goal_kind")]
    opt = torch.optim.Adam(kind, lr=1e-2)
    for _ in range(50):
        loss, parts = net.loss_of(net(images, states, desc), desc, privileged, displaced=displaced)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert parts["goal_kind_ce"] < 0.1
    with torch.no_grad():
        logit = net(images, states, desc)["goal_kind_logit"]
    assert logit[0] > 0 > logit[1]


def test_frames_mark_the_container_pushes_whose_goal_is_a_displacement(tiny, tmp_path):
    from ohil.data import store
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    task = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(displaced_goal=True))
    a = task.train_frames.arrays
    ds = PrimitiveDataset(tiny)
    names = ds.demo_names("train", "robot")
    for j, name in enumerate(names):
        p = store.task_from_json(ds.file["data"][name].attrs["task"]).primitives[0]
        assert a["displaced"][a["demo"] == j].tolist() == [p.kind == "push" and p.receptacle != "bin"] * int(
            (a["demo"] == j).sum()
        )
    from ohil.train.loop import LoopConfig, train

    _, parts = task.loss(task.model, task.sample_batch(0))
    assert "goal_kind_ce" in parts  # the trainer always hands the head its labels
    train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "run")
    learner, _ = load_learner(tmp_path / "run")
    assert learner.perception.config.displaced_goal
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert all(0 <= r["val_goal_kind_error"] <= 1 for r in rows)


def test_the_tracking_prior_keeps_the_crop_on_the_point_it_followed():
    """Two equal peaks: without a prior the crop goes to the first found; with the last
    frame's point near the other one, the prior moves the crop there; a peak much stronger
    than the prior's penalty still wins (the map is not overruled when it is sure)."""
    from ohil.models.perception import local_soft_argmax_pixels, track_prior

    logits = torch.full((1, 1, 16, 16), -10.0)
    logits[0, 0, 4, 3] = logits[0, 0, 4, 12] = 5.0  # two alike objects, 9 map pixels apart
    size = (32, 32)
    near_right = torch.tensor([[[24.0, 9.0]]])  # image pixels, close to the right peak (u 25, v 9)
    plain = local_soft_argmax_pixels(logits, size, 2)[0, 0]
    tracked = local_soft_argmax_pixels(track_prior(logits, size, near_right, 4.0), size, 2)[0, 0]
    assert plain[0] < 10 and tracked[0] > 20
    torch.testing.assert_close(tracked, torch.tensor([25.0, 9.0]), atol=0.3, rtol=0)
    logits[0, 0, 4, 3] = 40.0  # the map is sure of the left one
    sure = local_soft_argmax_pixels(track_prior(logits, size, near_right, 4.0), size, 2)[0, 0]
    assert sure[0] < 10


def test_tracking_follows_points_within_an_episode_and_is_set_by_the_evaluation(tiny, tmp_path):
    """With `track_sd` a rollout remembers where its second look found the points and the next
    frame's crops start from there; a fresh episode starts with no track, batched calls
    without a memory never track, `--track` reaches the learner and the result records it,
    and a body without a second look refuses it."""
    from ohil import sim
    from ohil.errors import UserError
    from ohil.evaluate import primitives as P
    from ohil.learners import begin_episode
    from ohil.learners.perception import MEMORY
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    task = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(refine=6, refine_points=2))
    train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "run")
    learner, _ = load_learner(tmp_path / "run")
    assert learner.track_sd == 0.0
    params = learner.adapt_to(None, task_descriptor(sim.ENVS["pick-place"](np.random.default_rng(0), "validation")))
    images, states = torch.rand(2, 3, 32, 32), torch.rand(2, 4)
    untracked = learner.explain(begin_episode(learner, params), images[:1], states[:1])
    learner.track_sd = 3.0
    episode = begin_episode(learner, params)
    first = learner.explain(episode, images[:1], states[:1])
    torch.testing.assert_close(first["crop_centres"], untracked["crop_centres"])  # nothing to follow yet
    torch.testing.assert_close(episode[MEMORY]["track"], first["crop_uv"])
    learner.explain(episode, images[1:], states[1:])
    seen = learner.perception(images[1:], states[1:], params["context"], track=first["crop_uv"], track_sd=3.0)
    torch.testing.assert_close(episode[MEMORY]["track"], seen["crop_uv"])
    assert MEMORY not in params and "track" not in begin_episode(learner, params)[MEMORY]
    batched = learner.explain(params, images, states)  # no memory: each frame on its own
    torch.testing.assert_close(batched["crop_centres"][:1], untracked["crop_centres"])
    result = P.evaluate_primitives(tmp_path / "run", "pick-place", 1, 1, videos=0, split="validation", track=2.0)
    assert result["track_sd"] == 2.0
    with pytest.raises(UserError, match="second look"):
        load_learner(tmp_path / "run")[0].track_sd = -1.0
    first_look = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions())
    train(first_look, LoopConfig(steps=2, eval_every=2), tmp_path / "first")
    with pytest.raises(UserError, match="second look"):
        load_learner(tmp_path / "first")[0].track_sd = 3.0


def test_a_large_image_with_a_small_trunk_reads_the_first_look_at_the_trunks_size():
    """With ``trunk_size`` the first look sees the image area-resized (the same maps as a
    perception built for the small image, fed that resize), the heat maps and positions stay in
    the large image's pixels, and the second look crops the large image itself: a point found
    in a sharp 128x128 frame is read there, not in its blur."""
    from torch.nn import functional as F

    cam = camera_model("far").to_dict()
    big = Perception(PerceptionConfig(image_size=(64, 64), trunk_size=(32, 32), camera=cam, refine=6, refine_scale=1))
    small = Perception(PerceptionConfig(image_size=(32, 32), camera=cam, refine=3, refine_scale=2))
    small.load_state_dict(big.state_dict())  # the same weights: the crop side is 12 in both
    images, states, context = torch.rand(2, 3, 64, 64), torch.rand(2, 4), torch.rand(2, 17)
    out = big(images, states, context)
    ref = small(F.interpolate(images, size=(32, 32), mode="area"), states, context)
    torch.testing.assert_close(out["logits"], ref["logits"])
    torch.testing.assert_close(out["uv"], 2 * ref["uv"])  # the same map, read in 64-pixel units
    assert big.config.map_size == (16, 16) and big.config.crop_size == 12
    point = torch.tensor([[[20.0, 30.0], [40.0, 10.0]]]).expand(2, -1, -1)
    world = big.back_project(point, torch.zeros(2, 2))
    torch.testing.assert_close(big.project(world), point, atol=1e-3, rtol=0)
    with pytest.raises(Exception, match="larger than the image"):
        PerceptionConfig(image_size=(32, 32), trunk_size=(64, 64), camera=cam)


def test_a_controller_learns_to_bear_the_perceptions_own_errors_out_of_fold(tiny, tmp_path):
    """`--controller-mode errors`: the --init perception estimates the frames of another
    store once; each training frame's controller input is its truth plus one of those demos'
    errors at the same point of the episode, of the same kind (a push's from a push). The
    perception stays as it was, only the controller learns, and best.pt is chosen on the
    controller's BC on the perception's estimates."""
    from ohil.errors import UserError
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable, relative_time

    np.testing.assert_allclose(relative_time(np.array([0, 0, 0, 1, 1, 2])), [0, 0.5, 1, 0, 1, 0])
    cfg = BCConfig(steps=3, batch_size=16, shift=0)
    train(PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions()), LoopConfig(steps=2), tmp_path / "a")
    with pytest.raises(UserError, match="--error-data"):
        PerceptionOptions(controller_mode="errors", init=str(tmp_path / "a"))
    options = PerceptionOptions(controller_mode="errors", init=str(tmp_path / "a"), error_data=str(tiny))
    task = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, options)
    bank = task.error_bank
    assert bank.push.any() and not bank.push.all() and len(bank.errors) == len(bank.push)
    batch = task.sample_batch(0)
    push = batch["privileged"][:, 7] > 0.5
    err = batch["input_error"]
    assert err.shape == (16, 8) and np.all(err[:, 7] == 0) and np.all(err[push, :3] == 0)
    assert np.abs(err[~push, :3]).sum() > 0  # a pick's target estimate is off somewhere
    before = {k: v.clone() for k, v in task.model.state_dict().items()}
    train(task, LoopConfig(steps=3, eval_every=3, lr=1e-2), tmp_path / "b")
    after = torch.load(tmp_path / "b" / "last.pt", weights_only=False)["model"]
    assert all(torch.equal(before[k], after[k]) for k in before if k.startswith("perception."))
    assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("controller."))
    config = json.loads((tmp_path / "b" / "config.json").read_text())["task"]
    assert config["error_bank"]["demos"] == len(bank.errors)
    metrics = [json.loads(line) for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    last = [m for m in metrics if "val_loss" in m][-1]
    assert last["val_loss"] == last["val_bc_on_estimates"] and "val_perception_loss" in last


def test_the_point_loss_is_the_second_looks_pixel_distance_and_trains_its_expectation():
    """``point_weight`` adds the smooth-L1 distance (image pixels) between each crop's expected
    position and its true point, over the points inside their crops; it alone reaches the
    second look's layers."""
    torch.manual_seed(0)
    model = Perception(PerceptionConfig(camera=camera_model("far").to_dict(), refine=6, refine_points=2))
    images, states, context = torch.rand(4, 3, 64, 64), torch.zeros(4, 4), torch.rand(4, 17)
    privileged = torch.tensor([[0.05 * i, 0.5, 0.02, -0.1, 0.55, -0.1, 0.55, 0.0] for i in range(4)])
    true_uv = model.project(model.label_points(privileged, context))[:, :2]
    with torch.no_grad():  # crops 0-3 pixels off their points (the untrained first look is anywhere)
        off = true_uv - model(images, states, context)["crop_centres"] + torch.rand(4, 2, 2) * 3
    out = model(images, states, context, jitter=torch.cat([off, torch.zeros(4, 1, 2)], 1))
    base, _ = model.loss_of(out, context, privileged)
    total, parts = model.loss_of(out, context, privileged, point_weight=2.0)
    local = true_uv - (out["crop_centres"] - 6)
    inside = ((local > 0) & (local < 12)).all(-1)
    assert inside.any()
    d = (out["crop_uv"] - true_uv).abs()
    expected = torch.where(d < 1, 0.5 * d**2, d - 0.5).sum(-1)[inside].mean()
    torch.testing.assert_close(torch.tensor(parts["crop_point_px"]), expected.detach(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(total - base, 2 * expected, atol=1e-5, rtol=1e-5)
    model.zero_grad()
    (total - base).backward()
    assert model.refiner[0].weight.grad.abs().sum() > 0
    assert (
        model.heads.weight.grad is None or model.heads.weight.grad.abs().sum() == 0
    )  # crops centred on detached peaks


def test_an_l1_position_loss_weighs_every_coordinate_by_its_absolute_error():
    """``position_loss="l1"`` replaces the squared error (decimetres) by the absolute one; an
    unknown name is refused with the choices."""
    from ohil.errors import UserError

    model = Perception(PerceptionConfig(camera=camera_model("far").to_dict()))
    images, states, context = torch.rand(3, 3, 64, 64), torch.zeros(3, 4), torch.rand(3, 17)
    privileged = torch.tensor([[0.05 * i, 0.5, 0.02, -0.1, 0.55, -0.1, 0.55, 0.0] for i in range(3)])
    out = model(images, states, context)
    mse, parts = model.loss_of(out, context, privileged, heatmap_weight=0.0)
    l1, _ = model.loss_of(out, context, privileged, heatmap_weight=0.0, position_loss="l1")
    err = ((out["estimate"][:, :7] - privileged[:, :7]) * 10).detach()
    torch.testing.assert_close(mse.detach(), (err**2).mean(), rtol=1e-5, atol=1e-6)  # picks: every coordinate
    torch.testing.assert_close(l1.detach(), err.abs().mean(), rtol=1e-5, atol=1e-6)
    with pytest.raises(UserError, match="mse"):
        model.loss_of(out, context, privileged, position_loss="l2")


def test_train_ensemble_writes_a_body_whose_controller_is_the_mean_of_several(tiny, tmp_path):
    """`ohil train ensemble`: the composed checkpoint loads as a perception learner with the
    same estimates as its body and the mean of its controllers' actions; it records its parts,
    its own controllers can be swapped in elsewhere, and a body of another kind is refused."""
    from typer.testing import CliRunner

    from ohil.cli import app
    from ohil.learners.oracle import ControllerEnsemble
    from ohil.train.bc import OracleTrainable
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    train(PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions()),
          LoopConfig(steps=2, eval_every=2), tmp_path / "perc")  # fmt: skip
    first = _oracle_run(tiny, tmp_path)
    train(OracleTrainable(PrimitiveDataset(tiny), cfg, 1), LoopConfig(steps=2, eval_every=2, seed=1), tmp_path / "o2")
    runner = CliRunner()
    out = tmp_path / "ensemble.pt"
    result = runner.invoke(
        app, ["train", "ensemble", "--body", str(tmp_path / "perc"), "--controllers", f"{first},{tmp_path / 'o2'}",
              "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    composed, ckpt = load_learner(out)
    body, _ = load_learner(tmp_path / "perc")
    members = [load_learner(p)[0] for p in (first, tmp_path / "o2")]
    assert isinstance(composed.controller, ControllerEnsemble) and composed.config.controllers == 2
    assert [m["step"] for m in ckpt["config"]["task"]["composed_from"]["controllers"]["ensemble"]] == [2, 2]
    images, states = torch.rand(3, 3, *body.image_size), torch.rand(3, 4)
    params = body.adapt_to(None, torch.rand(17))
    mine, theirs = composed.explain(params, images, states), body.explain(params, images, states)
    torch.testing.assert_close(mine["estimate"], theirs["estimate"])
    with torch.no_grad():
        mean = torch.stack([m(states, theirs["estimate"]) for m in members]).mean(0).clamp(-1, 1)
    torch.testing.assert_close(mine["action"], mean)
    from ohil.evaluate.primitives import swap_controller

    swap_controller(body, out)  # a composed body lends its members, flat
    assert len(body.controller.members) == 2
    torch.testing.assert_close(body.explain(params, images, states)["action"], mean)
    refused = runner.invoke(app, ["train", "ensemble", "--body", str(first), "--controllers", str(first),
                                  "--out", str(tmp_path / "x.pt")])  # fmt: skip
    assert refused.exit_code == 2 and "perceive-then-act" in refused.output
    assert not (tmp_path / "x.pt").exists()
    from ohil.errors import UserError

    with pytest.raises(UserError, match="mean of 2"):  # training takes one controller: say how
        PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(init=str(out)))
    task = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, PerceptionOptions(init=str(out), controller=str(first)))
    torch.testing.assert_close(
        task.model.state_dict()["perception.heads.weight"], ckpt["model"]["perception.heads.weight"]
    )


@pytest.mark.parametrize("coords", [True, False])
def test_a_second_look_without_coordinates_shifts_its_map_with_its_crop(coords):
    """With ``refine_coords=False`` the second look is translation-equivariant away from its
    crop's edges: a crop moved by one image pixel gives the same map moved by its crop pixels,
    so its peak can only follow the image. With coordinates it need not (it can learn where a
    point usually lies in a crop)."""
    torch.manual_seed(0)
    model = Perception(PerceptionConfig(camera=camera_model("far").to_dict(), refine=6, refine_coords=coords))
    images, context = torch.rand(1, 3, 64, 64), torch.rand(1, 17)
    with torch.no_grad():
        a, _ = model.second_look(images, context, torch.tensor([[[30.0, 30.0]]]))
        b, _ = model.second_look(images, context, torch.tensor([[[31.0, 30.0]]]))  # 2 crop pixels right
    x, y = a[0, 0, 5:-5, 7:-5], b[0, 0, 5:-5, 5:-7]  # the same image pixels, away from the edges
    x, y = x - x.mean(), y - y.mean()  # a constant is nothing to a softmax (the crop's norm moves it)
    same = bool((x - y).abs().max() < 0.02 * x.std())
    assert same != coords


def test_a_correction_without_keypoints_reads_zeros_in_their_place():
    """``correction_keypoints=False``: the correction MLP's keypoint inputs are zeros (and only
    those), so that the trunk's other channels cannot move the estimate."""
    torch.manual_seed(0)
    seen = {}
    for keypoints in (True, False):
        model = Perception(PerceptionConfig(camera=camera_model("far").to_dict(), correction_keypoints=keypoints))
        model.mlp[0].register_forward_hook(lambda m, args, out, k=keypoints: seen.__setitem__(k, args[0]))
        model(torch.rand(2, 3, 64, 64), torch.rand(2, 4), torch.rand(2, 17))
    n = 2 * model.config.filters
    assert seen[True][:, :n].abs().sum() > 0 and (seen[False][:, :n] == 0).all()
    assert seen[False][:, n:].abs().sum() > 0


def test_film_starts_as_the_identity_and_then_reads_the_context():
    """``film=True`` adds per-layer scales and shifts from the context that start at zero: the
    trunk of a model without them, loaded into one with them, gives the same maps; once the
    FiLM weights move, two contexts give trunks that differ by more than their bias channels
    can (the gradient reaches the FiLM weights)."""
    from ohil.checkpoints import load_weights

    torch.manual_seed(0)
    cam = camera_model("far").to_dict()
    plain, film = Perception(PerceptionConfig(camera=cam)), Perception(PerceptionConfig(camera=cam, film=True))
    new = load_weights(film, {"model": plain.state_dict(), "path": "plain", "kind": "perception"}, new_ok=True)
    assert sorted(new) and all(k.startswith("film.") for k in new)
    images, context = torch.rand(2, 3, 64, 64), torch.rand(2, 17)
    torch.testing.assert_close(film.trunk(images, context), plain.trunk(images, context))
    film.trunk(images, context).square().mean().backward()
    assert all(layer.weight.grad.abs().sum() > 0 for layer in film.film)
    with torch.no_grad():
        for layer in film.film:
            layer.weight.normal_(0, 0.5)
    one = film.trunk(images[:1], context[:1])
    other = film.trunk(images[:1], context[1:])
    assert not torch.allclose(one, other, atol=1e-3)


def test_relabelled_targets_are_the_scenes_other_objects_where_they_stand(tiny, tmp_path, sim):
    """``--relabel``: the table of a store's other objects holds each one's descriptor part and
    resting centre by the same convention that puts the true target on its privileged position
    (checked on every pick demo's first frame), and a batch relabelled at share 1 swaps every
    pick frame before the grasp for one of them (descriptor and position alike), every
    two-container pick's receptacle for the other container, and leaves pushes and the carry
    alone. Training with it needs a frozen controller, and a relabelled step runs."""
    from ohil.data import store
    from ohil.errors import UserError
    from ohil.learners.conditioned import object_descriptor
    from ohil.train.perception import (
        PerceptionOptions,
        PerceptionTrainable,
        perception_frames,
        relabel,
        relabel_table,
        resting_position,
    )  # fmt: skip

    data = PrimitiveDataset(tiny)
    frames = perception_frames(data, ("train",))
    names = frames.names
    assert names == data.demo_names("train", "robot")
    table = relabel_table(data, names)
    env = sim.make("pick-place", image_size=(64, 64))
    picks = preplaced = 0
    for i, name in enumerate(names):
        g = data.file["data"][name]
        task, placement = store.task_from_json(g.attrs["task"]), json.loads(g.attrs["placement"])
        p = task.primitives[0]
        two = (
            p.receptacle.startswith("container")
            and len([r for r in placement["receptacles"] if r.startswith("container")]) > 1
        )
        assert table.has_receptacle[i] == two
        if two:  # the other container, where it stands
            other = next(r for r in ("container0", "container1") if r != p.receptacle)
            np.testing.assert_allclose(table.receptacle_position[i], placement["receptacles"][other], atol=1e-6)
        if p.kind != "pick-place":
            assert table.n_objects[i] == 0
            continue
        picks += 1
        first = g["obs"]["privileged"][0]
        np.testing.assert_allclose(resting_position(task, placement, p.obj), first[:3], atol=2e-3)
        others = [j for j in range(len(task.objects)) if j != p.obj and j not in task.preplaced]
        assert table.n_objects[i] == len(others) >= 1
        env.reset(options={"task": task, "placement": store.placement_from_json(g.attrs["placement"])})
        for k, j in enumerate(others):  # where the simulator puts them, not only the convention
            np.testing.assert_allclose(table.objects[i, k], object_descriptor(task.objects[j]), atol=1e-6)
            np.testing.assert_allclose(table.object_positions[i, k], env.object_pos(j), atol=3e-3)
        preplaced += len(task.preplaced)
        assert table.has_receptacle[i] == (task.layout == "containers")
    env.close()
    assert picks and preplaced  # the tiny store has bin scenes with objects already in the bin
    idx = np.arange(len(frames))
    batch = frames.take(idx)
    out = relabel(batch, table, 1.0, np.random.default_rng(0))
    push = batch["privileged"][:, 7] > 0.5
    moved = (out["descriptor"][:, :10] != batch["descriptor"][:, :10]).any(1)
    assert (moved == (~push & batch["pre_grasp"])).all()
    assert (out["relabelled"][:, 0] == moved).all()
    changed = np.abs(out["privileged"] - batch["privileged"]).max(1) > 0
    assert not changed[push].any() and (out["privileged"][:, 5:] == batch["privileged"][:, 5:]).all()
    rec = table.has_receptacle[batch["demo"]] & ~push
    assert (out["relabelled"][:, 1] == rec).all()  # a push's receptacle is --relabel-push's
    assert (np.abs(out["privileged"][rec, 3:5] - batch["privileged"][rec, 3:5]).max(1) > 0.01).all()
    same = relabel(batch, table, 0.0, np.random.default_rng(0))
    assert (same["descriptor"] == batch["descriptor"]).all() and (same["privileged"] == batch["privileged"]).all()

    cfg = BCConfig(steps=1, batch_size=8, shift=0)
    with pytest.raises(UserError, match="frozen"):
        PerceptionOptions(relabel=0.5, controller_mode="estimates", controller=str(_oracle_run(tiny, tmp_path)))
    task = PerceptionTrainable(data, cfg, 0, PerceptionOptions(relabel=0.5, controller=str(tmp_path / "oracle")))
    a, b = task.sample_batch(3), task.sample_batch(3)
    assert (a["descriptor"] == b["descriptor"]).all()  # the same step, the same relabelling
    loss, _ = task.loss(task.model, a)
    assert torch.isfinite(loss)


def test_table_states_are_other_frames_states_only_where_the_target_rests(tiny, tmp_path, monkeypatch):
    """``--table-state``: at share 1 every pick frame whose target rests on the table (every frame
    before the grasp among them) reads another frame's robot state of the same batch, the carry
    (the target lifted) and pushes keep their own; at share 0 nothing changes. The perception
    reads the changed states and the controller the true ones."""
    from ohil.errors import UserError
    from ohil.train.perception import (
        RESTING_M,
        PerceptionOptions,
        PerceptionTrainable,
        perception_frames,
        shuffle_table_states,
    )  # fmt: skip

    data = PrimitiveDataset(tiny)
    frames = perception_frames(data, ("train",))
    batch = frames.take(np.arange(len(frames)))
    out = shuffle_table_states(batch, 1.0, np.random.default_rng(0))
    pick = batch["privileged"][:, 7] < 0.5
    lifted = batch["privileged"][:, 2] > batch["descriptor"][:, 9] / 10 + RESTING_M
    changed = out["table_state"]
    assert changed[pick & batch["pre_grasp"].astype(bool)].all()
    assert not changed[~pick].any() and not changed[lifted].any() and (pick & lifted).any()
    assert (out["state"] == batch["state"]).all()  # the controller's, untouched
    same = (out["perception_state"] == batch["state"]).all(1)
    assert same[~changed].all() and not same[changed].all()  # a draw may pick a frame's own state
    rows = {tuple(r) for r in batch["state"]}
    assert all(tuple(r) in rows for r in out["perception_state"][changed])
    none = shuffle_table_states(batch, 0.0, np.random.default_rng(0))
    assert not none["table_state"].any() and (none["perception_state"] == batch["state"]).all()
    grip = shuffle_table_states(batch, 1.0, np.random.default_rng(0), of="grip")
    assert (grip["perception_state"][:, :3] == batch["state"][:, :3]).all()  # the hand stays
    assert (grip["perception_state"][grip["table_state"], 3] != batch["state"][grip["table_state"], 3]).any()

    with pytest.raises(UserError, match="table-state"):
        PerceptionOptions(table_state=1.5, controller=str(_oracle_run(tiny, tmp_path)))
    with pytest.raises(UserError, match="table-state-of"):
        PerceptionOptions(table_state=0.5, table_state_of="hand", controller=str(tmp_path / "oracle"))
    cfg = BCConfig(steps=1, batch_size=16, shift=0)
    options = PerceptionOptions(table_state=1.0, controller=str(tmp_path / "oracle"), controller_mode="estimates")
    task = PerceptionTrainable(data, cfg, 0, options)
    a = task.sample_batch(3)
    assert (a["perception_state"] == task.sample_batch(3)["perception_state"]).all()  # the same step, the same draw
    seen = {}

    def spy(name, method, at):  # records the states, argument ``at`` of ``method``
        def call(*args, **kw):
            seen[name] = args[at]
            return method(*args, **kw)

        return call

    monkeypatch.setattr(task.model.perception, "forward", spy("perception", task.model.perception.forward, 1))
    monkeypatch.setattr(task.model.controller, "bc_loss", spy("controller", task.model.controller.bc_loss, 0))
    loss, _ = task.loss(task.model, a)
    assert torch.isfinite(loss)
    np.testing.assert_array_equal(seen["perception"].numpy(), a["perception_state"])
    np.testing.assert_array_equal(seen["controller"].numpy(), a["state"])


def test_relabelled_pushes_push_the_other_container_to_its_own_goal(tiny_container_push, tiny, tmp_path):
    """``--relabel-push``: at share 1 every two-container push frame before the container moves
    reads the other container's descriptor part and position, its goal moved with it (the same
    displacement); the moving frames, bin pushes and picks are left alone. Needs a frozen
    controller, and a relabelled step runs."""
    from ohil.data import store
    from ohil.errors import UserError
    from ohil.train.perception import (
        PerceptionOptions,
        PerceptionTrainable,
        perception_frames,
        relabel_pushes,
        relabel_table,
    )  # fmt: skip

    data = PrimitiveDataset(tiny_container_push)
    frames = perception_frames(data, ("train", "valid"), release=True)  # the store puts one subtask in each
    table = relabel_table(data, frames.names)
    for i, name in enumerate(frames.names):  # the other container, where it stands
        placement = json.loads(data.file["data"][name].attrs["placement"])
        others = [r for r in placement["receptacles"] if r.startswith("container")]
        assert table.has_receptacle[i] == (len(others) == 2)
        if len(others) == 2:
            task = store.task_from_json(data.file["data"][name].attrs["task"])
            other = next(r for r in others if r != task.primitives[0].receptacle)
            np.testing.assert_allclose(table.receptacle_position[i], placement["receptacles"][other], atol=1e-6)
    assert table.has_receptacle.any() and not table.has_receptacle.all()
    batch = frames.take(np.arange(len(frames)))
    out = relabel_pushes(batch, table, 1.0, np.random.default_rng(0))
    push = batch["privileged"][:, 7] > 0.5
    want = push & batch["still"].astype(bool) & table.has_receptacle[batch["demo"]]
    assert want.any() and (push & ~batch["still"].astype(bool)).any()
    assert (out["relabelled_push"] == want).all()
    np.testing.assert_allclose(out["privileged"][want, 3:5], table.receptacle_position[batch["demo"][want]])
    moved = out["privileged"][want, 5:7] - out["privileged"][want, 3:5]
    np.testing.assert_allclose(moved, batch["privileged"][want, 5:7] - batch["privileged"][want, 3:5], atol=1e-6)
    assert (out["descriptor"][want, 10:16] == table.receptacle[batch["demo"][want]]).all()
    assert (out["privileged"][~want] == batch["privileged"][~want]).all()
    assert (out["descriptor"][~want] == batch["descriptor"][~want]).all()
    np.testing.assert_allclose(out["centre"][want], out["privileged"][want, 3:7])
    assert (out["centre"][~want] == batch["centre"][~want]).all()

    with pytest.raises(UserError, match="frozen"):
        PerceptionOptions(relabel_push=0.5, controller_mode="estimates", controller=str(_oracle_run(tiny, tmp_path)))
    cfg = BCConfig(steps=1, batch_size=8, shift=0)
    options = PerceptionOptions(relabel_push=1.0, controller=str(tmp_path / "oracle"))
    task = PerceptionTrainable(PrimitiveDataset(tiny), cfg, 0, options)  # the wiring (tiny has no two-container push)
    loss, _ = task.loss(task.model, task.sample_batch(3))
    assert torch.isfinite(loss)


def test_relabelling_a_store_without_placements_names_the_problem(tmp_path):
    """A store whose demos record no task or placement (written outside the simulator) cannot be
    relabelled: a clear error that says so and what to do."""
    from conftest import make_synthetic_store
    from ohil.data.store import DataError
    from ohil.train.perception import relabel_table

    path = make_synthetic_store(tmp_path / "synthetic.h5")
    with pytest.raises(DataError, match="--relabel"):
        data = PrimitiveDataset(path)
        relabel_table(data, data.demo_names("train", "robot"))


def test_a_release_point_perception_learns_the_release_point_and_needs_a_controller_that_reads_it(tiny, tmp_path):
    """`--release-point`: the frames' pick receptacles are the release points, the body says it
    gives them (so the evaluation scores and feeds it by them), and a controller or --init run
    that reads the receptacle's centre is refused with the flag to change, and the other way."""
    from ohil.errors import UserError
    from ohil.train.bc import OracleTrainable, release_points
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable, tensors

    dataset = PrimitiveDataset(tiny)
    cfg = BCConfig(steps=2, batch_size=8, shift=0)
    for flag in (False, True):
        oracle = OracleTrainable(dataset, BCConfig(steps=2, batch_size=16, eval_every=2), 0, release_point=flag)
        train(oracle, LoopConfig(steps=2, eval_every=2), tmp_path / f"oracle_{flag}")
    with pytest.raises(UserError, match="--release-point"):
        PerceptionTrainable(
            dataset, cfg, 0, PerceptionOptions(controller=str(tmp_path / "oracle_False"), release_point=True)
        )
    with pytest.raises(UserError, match="--release-point"):
        PerceptionTrainable(dataset, cfg, 0, PerceptionOptions(controller=str(tmp_path / "oracle_True")))
    task = PerceptionTrainable(
        dataset, cfg, 0, PerceptionOptions(controller=str(tmp_path / "oracle_True"), release_point=True)
    )
    a = task.train_frames.arrays
    points = release_points(dataset, task.train_frames.names)
    pick = ~np.isnan(points[a["demo"], 0])
    np.testing.assert_array_equal(a["privileged"][pick, 3:5], points[a["demo"][pick]])
    train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "release")
    learner, _ = load_learner(tmp_path / "release")
    assert learner.release_point
    with pytest.raises(UserError, match="--release-point"):
        PerceptionTrainable(dataset, cfg, 0, PerceptionOptions(init=str(tmp_path / "release")))

    # a slot look added to that body and trained alone: every other weight stays the --init's
    look = PerceptionOptions(controller=str(tmp_path / "oracle_True"), init=str(tmp_path / "release"),
                             release_point=True, slot_crop=3, train_new=True, slot_share=0.5)  # fmt: skip
    task = PerceptionTrainable(dataset, cfg, 0, look)
    assert task.init_source["new_parameters"] == ["slot_look", "slot_look_head"]
    batch = task.sample_batch(0)  # half of it the frames that train the slot head
    assert len(batch["action"]) == 8 and batch["bin_pick"][4:].all() and batch["pre_grasp"][4:].all()
    # validation scores the slot head on the bin picks' spots: occupied ones called free, free ones called full
    task.val_frames, task.val_idx = task.train_frames, task.slot_idx
    metrics = task.validate(task.model)
    b = task.train_frames.take(task.slot_idx)
    with torch.no_grad():
        images, states, desc, _, _ = tensors(b)
        called = (task.model.perception(images, states, desc)["slot_logits"] > 0).numpy()
    occupied = b["occupied"]
    assert occupied.any() and (~occupied).any()
    assert metrics["val_slot_missed"] == (occupied & ~called).sum() / occupied.sum()
    assert metrics["val_slot_called_full"] == (~occupied & called).sum() / (~occupied).sum()
    before = {k: v.clone() for k, v in task.model.state_dict().items()}
    train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "look")
    after = torch.load(tmp_path / "look" / "last.pt", weights_only=False)["model"]
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith("perception.slot_look") for k in changed), changed
    with pytest.raises(UserError, match="nothing new"):
        PerceptionTrainable(dataset, cfg, 0, dataclasses.replace(look, init=str(tmp_path / "look")))
    # --keep: that body trained on (as on demos that drop), its slot look kept as it is
    kept = dataclasses.replace(look, init=str(tmp_path / "look"), train_new=False, keep=("slot_look", "slot_look_head"))
    task = PerceptionTrainable(dataset, cfg, 0, kept)
    before = {k: v.clone() for k, v in task.model.state_dict().items()}
    train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "kept")
    after = torch.load(tmp_path / "kept" / "last.pt", weights_only=False)["model"]
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert any(k.startswith("perception.convs") for k in changed), changed
    assert not any(k.startswith("perception.slot_look") or k.startswith("controller.") for k in changed), changed
    with pytest.raises(UserError, match="no such part"):
        PerceptionTrainable(dataset, cfg, 0, dataclasses.replace(kept, keep=("slot_looks",)))
    with pytest.raises(UserError, match="--train-new"):
        PerceptionOptions(controller=str(tmp_path / "oracle_True"), release_point=True, train_new=True)
    with pytest.raises(UserError, match="--slot-share"):
        PerceptionOptions(controller=str(tmp_path / "oracle_True"), slot_share=0.5)


def test_the_release_rule_on_the_true_scene_gives_the_envs_release_point(sim):
    """:func:`release_rule` on a bin's true centre, which spots hold objects (from the
    placement, :func:`occupied_slots`) and the robot state's hand gives the spot the env's rule
    gives, in every bin scene with at most one object inside; with two, the two free spots tie
    (the env breaks the tie by millimetres) and the rule's is one of them."""
    from ohil.data import store
    from ohil.models.perception import release_rule
    from ohil.sim.tasks import slot_offset
    from ohil.train.bc import occupied_slots

    env = sim.make("pick-place", image_size=(16, 16))
    checked = {0: 0, 1: 0, 2: 0}
    for seed in range(60):
        obs, _ = env.reset(seed=seed)
        if env.task.primitives[0].receptacle != "bin":
            continue
        occupied = occupied_slots(env.task, store.placement_to_json(env.placement))
        assert occupied.sum() == len(env.task.preplaced)
        truth = env.privileged_state(release=True)[3:5]
        got = release_rule(
            torch.as_tensor(env.receptacle_xy("bin"), dtype=torch.float32)[None], torch.as_tensor(occupied)[None],
            torch.as_tensor(obs["state"][:2])[None], slot_offset("bin"),
        )[0].numpy()  # fmt: skip
        n = int(occupied.sum())
        if n < 2:
            np.testing.assert_allclose(got, truth, atol=0.006)
        else:
            inside = [env.object_pos(i)[:2] for i in env.task.preplaced]
            assert min(np.linalg.norm(got - q) for q in inside) > 0.06
        checked[n] += 1
    assert min(checked.values()) >= 2, checked
    env.close()


def test_a_release_slots_perception_trains_its_heads_and_releases_by_the_rule(tiny):
    """With ``release_slots`` the estimate of a bin pick is the release rule on the estimated
    centre, the slot head's spots and the hand; a push keeps its receptacle and goal; the
    receptacle and its map train on the centre, and the bin and slot heads get gradients."""
    from ohil.models.perception import release_rule
    from ohil.sim.tasks import slot_offset
    from ohil.train.bc import Frames

    dataset = PrimitiveDataset(tiny)
    frames = Frames(dataset, "train", images=True, release=True)
    a = frames.arrays
    idx = np.r_[np.nonzero(a["bin_pick"])[0][:3], np.nonzero(a["privileged"][:, 7] > 0.5)[0][:3]]
    assert len(idx) == 6
    b = frames.take(idx)
    cfg = PerceptionConfig(image_size=dataset.image_shape, camera=camera_model("far").to_dict(),
                           release_slots=slot_offset("bin"))  # fmt: skip
    model = Perception(cfg)
    images = torch.as_tensor(b["image"]).permute(0, 3, 1, 2).float() / 255
    states, desc = torch.as_tensor(b["state"]), torch.as_tensor(b["descriptor"])
    with torch.no_grad():
        model.bin_head[-1].bias.fill_(10.0)  # say "the bin" everywhere
        out = model(images, states, desc)
    est, centre = out["estimate"], out["centre"]
    rule = release_rule(centre[:, 3:5], out["slot_logits"] > 0, states[:, :2], cfg.release_slots)
    torch.testing.assert_close(est[:3, 3:5], rule[:3])
    torch.testing.assert_close(est[:3, 5:7], rule[:3])
    torch.testing.assert_close(est[3:, 3:7], centre[3:, 3:7])  # pushes
    loss, parts = model.loss_of(
        model(images, states, desc), desc, torch.as_tensor(b["privileged"]), centre=torch.as_tensor(b["centre"]),
        occupied=torch.as_tensor(b["occupied"]), bin_pick=torch.as_tensor(b["bin_pick"]),
        slot_mask=torch.as_tensor(b["bin_pick"]),
    )  # fmt: skip
    loss.backward()
    assert {"bin_ce", "slot_ce"} <= set(parts)
    assert model.slot_head[0].weight.grad.abs().sum() > 0 and model.bin_head[0].weight.grad.abs().sum() > 0
    np.testing.assert_array_equal(b["centre"][3:], b["privileged"][3:, 3:7])  # a push's centre is its own


@pytest.mark.parametrize("slot_crop, slot_window", [(0, 0), (6, 0), (0, 3)])
def test_the_slot_loss_reaches_the_trunk_only_with_the_one_sample_head(slot_crop, slot_window):
    """The slot head's loss trains the trunk when the head reads one sample of the trunk's maps
    (stage 6's); with a slot look (crops of the image through convs of its own) or a window of
    the trunk's maps (detached) it trains its own head alone. A spot's logit reads the pixels
    around that spot: it moves when they change, and the other image's logits do not; a slot
    look's logits do not move when pixels far from every spot do."""
    from ohil.errors import UserError
    from ohil.models.perception import SLOT_LOOK_Z, SLOTS
    from ohil.sim.tasks import slot_offset

    cfg = PerceptionConfig(image_size=(64, 64), filters=8, conv_layers=2, hidden=16, camera=camera_model("far").to_dict(),
                           release_slots=slot_offset("bin"), slot_crop=slot_crop, slot_window=slot_window)  # fmt: skip
    torch.manual_seed(0)
    model = Perception(cfg)
    images, context = torch.rand(2, 3, 64, 64), torch.rand(2, 17)
    centre = torch.tensor([[0.0, 0.65], [0.1, 0.6]])
    logits = model.slot_logits(model.trunk(images, context), centre, context, images)
    assert logits.shape == (2, 4)
    trunk_grad = torch.autograd.grad(logits.sum(), model.convs[0].weight, allow_unused=True)[0]
    if not (slot_crop or slot_window):
        assert trunk_grad is not None and trunk_grad.abs().sum() > 0
        return
    assert trunk_grad is None
    head = model.slot_look_head if slot_crop else model.slot_window_head
    assert not hasattr(model, "slot_head")
    assert head[0].in_features == (2 * 16 if slot_crop else 9 * 8) + 4
    spots = centre[:, None] + SLOTS * cfg.release_slots
    uv = model.project(torch.cat([spots, torch.full((2, 4, 1), cfg.receptacle_z + SLOT_LOOK_Z)], -1))
    u, v = uv[0, 0].round().long().tolist()
    near, far = images.clone(), images.clone()
    near[0, :, v - 2 : v + 2, u - 2 : u + 2] = 0.0  # inside spot 0's crop of the first image
    far[:, :, :3, :3] = 0.0  # the image's corner: no spot's crop
    with torch.no_grad():
        base = model.slot_logits(model.trunk(images, context), centre, context, images)
        moved = model.slot_logits(model.trunk(near, context), centre, context, near)
        still = model.slot_logits(model.trunk(far, context), centre, context, far)
    assert (moved[0, 0] - base[0, 0]).abs() > 0 and torch.equal(moved[1], base[1])
    if slot_crop:  # (the trunk's group norms see the whole image)
        torch.testing.assert_close(still, base)
    with pytest.raises(UserError, match="release_slots"):
        PerceptionConfig(image_size=(64, 64), camera=camera_model("far").to_dict(), slot_crop=4)
    with pytest.raises(UserError, match="slot_window"):
        PerceptionConfig(image_size=(64, 64), camera=camera_model("far").to_dict(), release_slots=0.04, slot_crop=4,
                         slot_window=3)  # fmt: skip


def test_a_push_never_reads_the_slot_head():
    """A push keeps its receptacle and goal whatever the slot head says (stage 7 changes only the
    slot head of stage 6, so its push rows are stage 6's); a bin pick's release point moves with it."""
    from ohil.sim.tasks import slot_offset

    cfg = PerceptionConfig(image_size=(64, 64), filters=8, conv_layers=2, hidden=16, camera=camera_model("far").to_dict(),
                           release_slots=slot_offset("bin"), slot_crop=6)  # fmt: skip
    torch.manual_seed(0)
    model = Perception(cfg).eval()
    with torch.no_grad():
        model.bin_head[-1].bias.fill_(10.0)  # the bin head says "bin" on every frame
    images, states, context = torch.rand(4, 3, 64, 64), torch.rand(4, 4), torch.rand(4, 17)
    context[:, -1] = torch.tensor([1.0, 1.0, 0.0, 0.0])  # two pushes, two picks
    with torch.no_grad():
        before = model(images, states, context)
        for p in model.slot_look_head.parameters():
            p.copy_(torch.randn_like(p) * 3)
        after = model(images, states, context)
    assert not torch.equal(before["slot_logits"], after["slot_logits"])
    assert torch.equal(before["estimate"][:2], after["estimate"][:2])  # the pushes: bit for bit
    assert not torch.equal(before["estimate"][2:, 3:7], after["estimate"][2:, 3:7])  # the picks' release points


@pytest.mark.parametrize("push", [False, True])
def test_a_held_scene_is_not_estimated_again_and_the_actions_are_the_same(push):
    """Within an episode whose held points cover what the scene heads write (a pick's release
    point, a push's displaced goal), the heads run on the first frame only; every estimate and
    action is the one the body gives when it runs them on every frame."""
    from ohil.learners import begin_episode
    from ohil.learners.oracle import OracleConfig
    from ohil.learners.perception import PerceiveActConfig, PerceiveActPolicy
    from ohil.sim.tasks import slot_offset

    cfg = PerceptionConfig(image_size=(32, 32), filters=8, conv_layers=2, hidden=16, camera=camera_model("far").to_dict(),
                           trunk_size=(16, 16), displaced_goal=True, release_slots=slot_offset("bin"))  # fmt: skip
    body = PerceiveActConfig(cfg, OracleConfig(state_dim=4, privileged_dim=8, action_dim=4, hidden=16),
                             hold=("goal", "receptacle"))  # fmt: skip
    torch.manual_seed(0)
    model = PerceiveActPolicy(body).eval()
    with torch.no_grad():
        model.perception.bin_head[-1].bias.fill_(10.0)  # every pick is a bin pick: the release rule applies
        model.perception.goal_kind[-1].bias.fill_(10.0)  # every push goal is displaced
        model.perception.goal_offset.fill_(0.05)
    descriptor = np.zeros(17, np.float32)
    descriptor[16] = float(push)
    params = model.adapt_to(None, descriptor)
    images, states = torch.rand(5, 1, 3, 32, 32), torch.rand(5, 1, 4)
    calls = []
    model.perception.goal_kind.register_forward_hook(lambda *_: calls.append("goal_kind"))
    model.perception.slot_head.register_forward_hook(lambda *_: calls.append("slot"))
    skipping, every = begin_episode(model, params), begin_episode(model, params)
    for t, (image, state) in enumerate(zip(images, states, strict=True)):
        calls.clear()
        a = model.explain(skipping, image, state)
        ran = bool(calls)
        model._scene_held = lambda memory: False  # the old way: the heads on every frame
        b = model.explain(every, image, state)
        del model._scene_held
        assert torch.equal(a["estimate"], b["estimate"]) and torch.equal(a["action"], b["action"])
        assert ran == (t == 0), t
    # without an episode memory (training, batched calls) every frame gets the heads
    calls.clear()
    model.explain(params, images[1], states[1])
    assert calls


def test_area_resize_is_interpolate_area():
    """The first look's resize: the average pool for whole-number factors, bit for bit
    ``F.interpolate(mode="area")``; other sizes go through interpolate."""
    import torch.nn.functional as F

    from ohil.models.perception import area_resize

    torch.manual_seed(0)
    for size, to in [((128, 128), (64, 64)), ((128, 128), (32, 32)), ((96, 96), (64, 64)), ((64, 128), (32, 64))]:
        x = torch.rand(2, 3, *size)
        assert torch.equal(area_resize(x, to), F.interpolate(x, size=to, mode="area")), (size, to)


def test_a_rollouts_constants_give_the_first_convs_output_and_follow_the_context():
    """``forward(..., constants={})``: the trunk's and the second look's first convs read the
    image's channels alone and add what the episode's constant channels give; the outputs are
    the uncached pass's up to float rounding, on every frame, and a new context (or a new batch
    size) recomputes the constants rather than reusing the old ones."""
    cfg = PerceptionConfig(image_size=(32, 32), filters=8, conv_layers=3, hidden=16, camera=camera_model("far").to_dict(),
                           trunk_size=(16, 16), refine=4, refine_points=2)  # fmt: skip
    torch.manual_seed(0)
    model = Perception(cfg).eval()
    for p in model.parameters():  # no zero-initialised parts: every channel counts
        torch.nn.init.normal_(p, std=0.3)
    constants: dict = {}
    made, contexts = [], [torch.randn(17)] * 2 + [torch.randn(17)] * 2
    with torch.no_grad():
        for t, context in enumerate(contexts):
            n = 2 if t == 3 else 1
            images, states = torch.rand(n, 3, 32, 32), torch.rand(n, 4)
            cached = model(images, states, context, constants=constants)
            plain = model(images, states, context)
            for key in ("logits", "crop_logits", "crop_uv", "estimate"):
                assert torch.allclose(cached[key], plain[key], atol=1e-4, rtol=1e-4), (t, key)
            assert torch.equal(constants["context"], context.expand(n, -1))
            made.append(constants["trunk"])
    assert made[1] is made[0] and made[2] is not made[1] and made[3] is not made[2]
    assert constants["trunk"].shape == (2, 8, 8, 8) and constants["crop"].shape == (4, 8, 16, 16)


def test_an_ensembles_stacked_step_is_its_members_mean_and_follows_their_weights():
    """Without gradients the ensemble runs its members' layers stacked (one batched product a
    layer): the members' mean action, as the loop over them gives it (with gradients), and
    made again when a member's weights change."""
    from ohil.learners.oracle import ControllerEnsemble, OracleConfig, OracleStatePolicy

    torch.manual_seed(0)
    cfg = OracleConfig(state_dim=4, privileged_dim=8, action_dim=4, hidden=16, relative=True)
    ensemble = ControllerEnsemble([OracleStatePolicy(cfg) for _ in range(3)])
    state, privileged = torch.rand(5, 4), torch.rand(5, 8)
    for _ in range(2):
        with torch.no_grad():
            stacked = ensemble(state, privileged)
        looped = torch.stack([m(state, privileged) for m in ensemble.members]).mean(0)
        torch.testing.assert_close(stacked, looped, rtol=1e-5, atol=1e-6)
        with torch.no_grad():
            ensemble.members[1].net[0].weight.add_(0.5)  # the next pass must see it
