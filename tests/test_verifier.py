"""The receptacle verifier (`ohil train verifier`, :mod:`ohil.models.verifier`): its map peaks and
window, two-container scene stores (`ohil generate scenes --layout containers`), the trainer's
refusals and that only the verifier learns, and the body's first-frame choice in a rollout."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ohil.data.store import DataError
from ohil.errors import UserError


def test_map_peaks_are_the_highest_apart_and_the_window_masks_only_its_map():
    from ohil.models.verifier import map_peaks, window_mask

    logits = torch.zeros(1, 16, 16)
    logits[0, 3, 4], logits[0, 3, 5], logits[0, 12, 10] = 5.0, 4.0, 3.0  # (3, 5) is beside the first
    points, values = map_peaks(logits, (64, 64), 2, separation=2)
    # pixel centres of a 16-map over a 64-image: (index + 0.5) * 4
    torch.testing.assert_close(points[0], torch.tensor([[18.0, 14.0], [42.0, 50.0]]))
    torch.testing.assert_close(values[0], torch.tensor([5.0, 3.0]))
    maps = torch.randn(1, 2, 16, 16)
    centres = torch.tensor([[[float("nan"), float("nan")], [42.0, 50.0]]])
    masked = window_mask(maps, (64, 64), centres, half=6.0)
    assert torch.equal(masked[0, 0], maps[0, 0])  # NaN: the whole map
    kept = torch.isfinite(masked[0, 1])
    assert kept.sum() == 9 and kept[12, 10] and not kept[3, 4]  # 3 x 3 map pixels within 6 image pixels


def test_a_container_scene_store_holds_both_containers_of_push_and_pick_scenes(container_scenes, sim):
    from ohil.data.scenes import read_scenes

    scenes = read_scenes(container_scenes / "train.h5")
    assert scenes["layout"] == "containers" and scenes["texture_split"] == "train"
    assert len(scenes["image"]) == 12 and not scenes["occupied"].any()
    assert np.isfinite(scenes["other"]).all()
    assert (np.linalg.norm(scenes["centre"] - scenes["other"], axis=1) > 0.1).all()  # two containers apart
    assert set(scenes["descriptor"][:, 16].tolist()) == {0.0, 1.0}  # pushes and picks in turn
    again = read_scenes(container_scenes / "train.h5")
    assert np.array_equal(again["image"], scenes["image"])  # a pure function of the seed


def test_the_trainers_take_only_their_own_layout(container_scenes, make_scenes, tmp_path):
    from ohil.train.slot import SlotConfig, SlotTrainable
    from ohil.train.verifier import VerifierTrainable, VerifierTrainConfig

    assert make_scenes(tmp_path / "bin.h5", 3, layout="bin")["merged"]
    with pytest.raises(DataError, match="--layout containers"):
        VerifierTrainable(VerifierTrainConfig("checkpoints/perception_slot.pt", str(tmp_path / "bin.h5")))
    with pytest.raises(DataError, match="--layout bin"):
        SlotTrainable(SlotConfig("checkpoints/perception_slot.pt", str(container_scenes / "train.h5")))
    with pytest.raises(DataError, match="train textures"):
        VerifierTrainable(
            VerifierTrainConfig("checkpoints/perception_slot.pt", str(container_scenes / "validation.h5"))
        )


def test_only_the_verifier_learns_and_the_body_with_it_loads(refined_body, container_scenes, train_only, tmp_path):
    from ohil.learners import load_learner
    from ohil.train.verifier import VerifierTrainable, VerifierTrainConfig

    cfg = VerifierTrainConfig(str(refined_body), str(container_scenes / "train.h5"),
                              str(container_scenes / "validation.h5"), batch_size=4)  # fmt: skip
    summary = train_only(VerifierTrainable(cfg, 0), "verifier.", tmp_path / "run")
    assert {"val_true_right", "val_map_right", "val_choice_right"} <= set(summary["last"])
    learner, _ = load_learner(tmp_path / "run")
    assert learner.verifier is not None and learner.verify
    from ohil.evaluate import primitives as P

    result = P.evaluate_primitives(tmp_path / "run", "push", 1, 1, videos=0, split="validation", verify=False)
    assert result["verify"] is False and "--no-verify" in P.options_label(result)
    body, _ = load_learner(refined_body)
    assert body.verifier is None and not body.verify
    with pytest.raises(UserError, match="no receptacle verifier"):
        body.verify = True
    body.verify = False  # nothing to turn off: allowed


def test_the_verifier_learns_to_tell_the_named_container(refined_body, container_scenes):
    """Overfit: a few steps on the store's own scenes tell the named container from the other."""
    from ohil.train.verifier import VerifierTrainable, VerifierTrainConfig

    cfg = VerifierTrainConfig(str(refined_body), str(container_scenes / "train.h5"), batch_size=11)
    task = VerifierTrainable(cfg, 0)
    opt = torch.optim.Adam(task.model.verifier.parameters(), 3e-3)
    batch = task.sample_batch(0)
    first = None
    for _ in range(60):
        loss, _ = task.loss(task.model, batch)
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < 0.5 * first


def _episode_estimates(learner, context, frames, states):
    from ohil.learners import begin_episode

    params = begin_episode(learner, {"context": context})
    return [learner.explain(params, f[None], s[None]) for f, s in zip(frames, states, strict=True)], params


def test_the_first_frame_choice_moves_the_receptacle_and_the_window_follows_it(refined_body, monkeypatch):
    """A verifier that prefers the map's second peak: the body looks there from the first frame on;
    without it (--no-verify) the actions are the plain body's; a bin pick never asks it."""
    from ohil.learners import MEMORY, load_learner
    from ohil.learners.perception import PerceiveActPolicy
    from ohil.models.verifier import VerifierConfig, map_peaks

    body, _ = load_learner(refined_body)
    learner = PerceiveActPolicy(dataclasses.replace(body.config, verifier=VerifierConfig(beta=0.0, window=8.0)))
    learner.load_state_dict(body.state_dict(), strict=False)
    learner.eval()
    torch.manual_seed(0)
    h, w = body.image_size
    frames, states = torch.rand(3, 3, h, w), torch.zeros(3, body.config.controller.state_dim)
    monkeypatch.setattr("ohil.learners.perception._container", lambda out: True)
    context = torch.zeros(17)
    context[16] = 1.0  # a push
    maps = body.perception.heatmap_logits(frames[:1], context[None])[:, 1]
    peaks, _ = map_peaks(maps, (h, w), 3, 2)
    second = peaks[0, 1]

    def prefer_second(images, points, ctx):  # highest score at the map's second peak
        return -(points - second).norm(dim=-1)

    learner.verifier.score = prefer_second
    plain, _ = _episode_estimates(body, context, frames, states)
    outs, params = _episode_estimates(learner, context, frames, states)
    memory = params[MEMORY]
    assert int(outs[0]["verifier"]["chosen"][0]) == 1
    for out in outs:  # every frame's receptacle crop within the window around the chosen point
        assert (out["crop_centres"][0, 1] - second).abs().max() <= 8.0 + 1e-4
    assert memory["look_at"] is not None
    assert not torch.allclose(outs[0]["estimate"][:, 3:5], plain[0]["estimate"][:, 3:5])
    learner.verify = False
    off, _ = _episode_estimates(learner, context, frames, states)
    for a, b in zip(off, plain, strict=True):
        torch.testing.assert_close(a["action"], b["action"])
    monkeypatch.setattr("ohil.learners.perception._container", lambda out: False)  # a bin: never asked
    learner.verify = True
    learner.verifier.score = None  # would fail if called
    untouched, _ = _episode_estimates(learner, context, frames, states)
    for a, b in zip(untouched, plain, strict=True):
        torch.testing.assert_close(a["action"], b["action"])


def test_scene_objects_are_a_picks_target_and_other_table_objects(container_scenes, sim):
    from ohil.data import store
    from ohil.data.scenes import read_scenes, scene_objects

    path = container_scenes / "train.h5"
    targets, others = scene_objects(path)
    push = read_scenes(path)["descriptor"][:, 16] > 0.5
    assert np.isnan(others[push]).all()
    with store.open_store(path, "scenes") as f:
        tasks, placements = f["data"]["task"].asstr()[()], f["data"]["placement"].asstr()[()]
    for i in np.nonzero(~push)[0]:
        spec, placed = store.task_from_json(tasks[i]), store.placement_from_json(placements[i])
        table = [j for j in range(len(spec.objects)) if j not in spec.preplaced]
        rows = others[i][np.isfinite(others[i, :, 0])]
        assert len(rows) == len(table) - 1  # every table object but the target
        assert not np.isclose(rows[:, :2], targets[i, :2]).all(-1).any()
        for x, y, z in rows:  # each stands where it was placed, at its half height
            j = next(j for j in table if np.allclose(placed.objects[j][:2], (x, y)))
            assert z == pytest.approx(spec.objects[j].half_size[2])


def _target_body(refined_body, tmp_path):
    """The tiny body with an untrained target locator (what a target verifier needs), as a checkpoint."""
    from ohil.checkpoints import atomic_save, load_checkpoint
    from ohil.config import to_dict
    from ohil.learners import load_learner
    from ohil.learners.perception import PerceiveActPolicy
    from ohil.models.locator import LocatorConfig

    body, _ = load_learner(refined_body)
    small = LocatorConfig(crop=8, side=16, filters=8, hidden=16, passes=1, point="target")
    learner = PerceiveActPolicy(dataclasses.replace(body.config, target_locator=small))
    learner.load_state_dict(body.state_dict(), strict=False)
    ckpt = load_checkpoint(refined_body)
    ckpt["config"]["task"]["model"] = to_dict(learner.config)
    ckpt["model"] = learner.state_dict()
    path = tmp_path / "target_body.pt"
    atomic_save({k: v for k, v in ckpt.items() if k not in ("path", "sha256")}, path)
    return path


def test_a_target_verifier_trains_on_picks_of_either_layout_and_only_it_learns(
    refined_body, container_scenes, make_scenes, train_only, tmp_path
):
    from ohil.checkpoints import CheckpointError
    from ohil.learners import load_learner
    from ohil.models.verifier import VerifierConfig
    from ohil.train.verifier import VerifierTrainable, VerifierTrainConfig

    small = VerifierConfig(crop=6, side=16, filters=8, point="target")
    scenes = [str(container_scenes / "train.h5")]
    with pytest.raises(CheckpointError, match="no target locator"):
        VerifierTrainable(VerifierTrainConfig(str(refined_body), scenes, verifier=small))
    body = _target_body(refined_body, tmp_path)
    assert make_scenes(tmp_path / "pushes.h5", 2, layout="pushes")["merged"]
    with pytest.raises(DataError, match="--layout bin"):
        VerifierTrainable(VerifierTrainConfig(str(body), [str(tmp_path / "pushes.h5")], verifier=small))
    assert make_scenes(tmp_path / "bin.h5", 3, layout="bin")["merged"]
    cfg = VerifierTrainConfig(str(body), [*scenes, str(tmp_path / "bin.h5")], [str(container_scenes / "validation.h5")],
                              small, batch_size=4)  # fmt: skip
    task = VerifierTrainable(cfg, 0)
    from ohil.data.scenes import read_scenes

    picks = int((read_scenes(container_scenes / "train.h5")["descriptor"][:, 16] < 0.5).sum())
    assert task.scene_counts["train"] == picks + 3  # a bin store's scenes are all picks
    batch = task.sample_batch(0)
    assert torch.equal(batch["points"], task.sample_batch(0)["points"])  # a pure function of the step
    assert batch["labels"][:, 0].eq(1).all() and batch["labels"][:, 1].eq(0).all()
    summary = train_only(task, "target_verifier.", tmp_path / "run")
    assert {"val_true_right", "val_map_right", "val_choice_right"} <= set(summary["last"])
    learner, _ = load_learner(tmp_path / "run")
    assert learner.target_verifier is not None and learner.verifier is None and learner.verify
    with pytest.raises(UserError, match="must check the target"):
        dataclasses.replace(learner.config, target_verifier=VerifierConfig())
    with pytest.raises(UserError, match="starts the target locator"):
        dataclasses.replace(learner.config, target_locator=None)


def test_a_target_verifiers_choice_starts_the_target_locator_on_a_picks_first_frame(refined_body, tmp_path):
    """A target verifier that prefers the target map's second peak: the target locator starts
    there, on the target's plane; where it prefers the map's own peak, or with --no-verify, the
    body acts as without it; a push never asks it."""
    from ohil.learners import load_learner
    from ohil.learners.perception import PerceiveActPolicy
    from ohil.models.verifier import VerifierConfig, map_peaks

    body, _ = load_learner(_target_body(refined_body, tmp_path))
    learner = PerceiveActPolicy(dataclasses.replace(body.config, target_verifier=VerifierConfig(point="target",
                                                                                                beta=0.0)))  # fmt: skip
    learner.load_state_dict(body.state_dict(), strict=False)
    learner.eval()
    torch.manual_seed(0)
    h, w = body.image_size
    frames, states = torch.rand(3, 3, h, w), torch.zeros(3, body.config.controller.state_dim)
    pick = torch.zeros(17)
    pick[9] = 0.25  # a half height of 2.5 cm
    maps = body.perception.heatmap_logits(frames[:1], pick[None])[:, 0]
    peaks, _ = map_peaks(maps, (h, w), 3, 2)

    def prefer(k):
        return lambda images, points, ctx: -(points - peaks[0, k]).norm(dim=-1)

    learner.target_verifier.score = prefer(1)
    outs, _ = _episode_estimates(learner, pick, frames, states)
    plain, _ = _episode_estimates(body, pick, frames, states)
    assert int(outs[0]["target_verifier"]["chosen"][0]) == 1
    start = outs[0]["located_target"]["from"]
    torch.testing.assert_close(start, peaks[0, 1:2], atol=1e-3, rtol=0)  # on the plane, back to the same pixel
    assert not torch.allclose(outs[0]["estimate"][:, :3], plain[0]["estimate"][:, :3])
    learner.target_verifier.score = prefer(0)  # the map's own peak: the body's own start
    same, _ = _episode_estimates(learner, pick, frames, states)
    learner.verify = False
    off, _ = _episode_estimates(learner, pick, frames, states)
    for a, b, c in zip(same, off, plain, strict=True):
        torch.testing.assert_close(a["action"], c["action"])
        torch.testing.assert_close(b["action"], c["action"])
    learner.verify = True
    learner.target_verifier.score = None  # would fail if called
    push = torch.zeros(17)
    push[16] = 1.0
    for a, b in zip(_episode_estimates(learner, push, frames, states)[0], _episode_estimates(body, push, frames,
                                                                                             states)[0], strict=True):  # fmt: skip
        torch.testing.assert_close(a["action"], b["action"])
