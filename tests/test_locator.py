"""The receptacle locator (`ohil train locator`, :mod:`ohil.models.locator`): its looks, the
perception's receptacle override, the trainer's refusals and that only the locator learns, that it
learns to find a point off its crop's centre, and the body's first-frame use of it in a rollout."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ohil.data.store import DataError
from ohil.errors import UserError


def _constant(offset):
    """A stand-in for the locator's network: the same offset for every crop."""
    offset = torch.as_tensor(offset, dtype=torch.float32)
    return lambda crops, part, constants=None: offset.expand(len(crops), 2)


def test_each_look_starts_where_the_last_one_put_the_receptacle():
    from ohil.models.locator import Locator, LocatorConfig

    locator = Locator(LocatorConfig(crop=8, side=16, passes=3))
    images, context = torch.rand(2, 3, 32, 32), torch.rand(2, 17)
    out = locator.offsets(images, torch.full((2, 2), 16.0), context)
    assert out.shape == (2, 2) and torch.isfinite(out).all()
    locator.forward = _constant([1.0, -0.5])
    found = locator.locate(images, torch.tensor([[10.0, 10.0], [20.0, 5.0]]), context)
    torch.testing.assert_close(found, torch.tensor([[13.0, 8.5], [23.0, 3.5]]))
    with pytest.raises(UserError, match="multiple of 8"):
        LocatorConfig(side=20)


def test_a_locators_episode_constants_change_only_the_float_rounding():
    """A rollout's locator convolves only the crop's channels and adds what the part and coordinate
    channels give (computed once an episode): the same offsets within float rounding, and a new
    context makes new constants."""
    from ohil.models.locator import Locator, LocatorConfig

    torch.manual_seed(0)
    locator = Locator(LocatorConfig(crop=8, side=16, filters=8, hidden=16, passes=2)).eval()
    images, points = torch.rand(2, 3, 32, 32), torch.tensor([[12.0, 14.0], [20.0, 9.0]])
    constants = {}
    with torch.no_grad():
        for _ in range(2):
            context = torch.rand(2, 17)
            plain = locator.locate(images, points, context)
            torch.testing.assert_close(locator.locate(images, points, context, constants=constants), plain)
            assert torch.equal(constants["context"], context)  # made again for the new context
            torch.testing.assert_close(locator.locate(images, points, context, constants=constants), plain)


def test_the_locator_learns_a_point_off_its_crops_centre():
    """A bright square anywhere within 4 pixels of the crop's centre: a few hundred steps find it
    to well under the 2.3 pixels' mean error of answering the crop's centre."""
    from ohil.models.locator import Locator, LocatorConfig

    torch.manual_seed(0)
    locator = Locator(LocatorConfig(crop=8, side=16, filters=8, hidden=32))
    opt = torch.optim.Adam(locator.parameters(), 3e-3)

    def batch(n):
        where = torch.randint(4, 12, (n, 2))
        crops = torch.zeros(n, 3, 16, 16)
        for i, (u, v) in enumerate(where.tolist()):
            crops[i, :, v - 1 : v + 2, u - 1 : u + 2] = 1.0
        return crops, where.float() + 0.5 - 8.0  # the square's centre from the crop's, pixels

    for _ in range(300):
        crops, target = batch(32)
        loss = (locator(crops, torch.zeros(32, 6)) - target).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    crops, target = batch(256)
    with torch.no_grad():
        err = (locator(crops, torch.zeros(256, 6)) - target).abs().mean()
    assert target.abs().mean() > 1.5 and err < 0.5 * target.abs().mean()


def test_the_perception_takes_a_given_receptacle_before_its_scene_heads(refined_body):
    from ohil.learners import load_learner

    body, _ = load_learner(refined_body)
    p = body.perception.eval()
    h, w = body.image_size
    torch.manual_seed(0)
    images, states = torch.rand(2, 3, h, w), torch.zeros(2, body.config.controller.state_dim)
    context = torch.zeros(2, 17)
    plain = p(images, states, context)
    given = torch.tensor([[0.05, 0.6], [float("nan"), float("nan")]])
    out = p(images, states, context, receptacle_at=given)
    torch.testing.assert_close(out["estimate"][0, 3:5], given[0])
    torch.testing.assert_close(out["estimate"][1], plain["estimate"][1])  # NaN: its own
    torch.testing.assert_close(out["estimate"][:, :3], plain["estimate"][:, :3])


def test_the_trainer_takes_training_scenes_and_only_the_locator_learns(
    refined_body, container_scenes, make_scenes, train_only, tmp_path
):
    from ohil.data.scenes import read_scenes
    from ohil.evaluate import primitives as P
    from ohil.learners import load_learner
    from ohil.models.locator import LocatorConfig
    from ohil.train.locator import LocatorTrainable, LocatorTrainConfig

    small = LocatorConfig(crop=8, side=16, filters=8, hidden=16)
    with pytest.raises(DataError, match="train textures"):
        LocatorTrainable(
            LocatorTrainConfig(str(refined_body), [str(container_scenes / "validation.h5")], locator=small)
        )
    assert make_scenes(tmp_path / "bin.h5", 3, layout="bin")["merged"]
    cfg = LocatorTrainConfig(
        str(refined_body), [str(container_scenes / "train.h5"), str(tmp_path / "bin.h5")],
        [str(container_scenes / "validation.h5")], small, batch_size=4,
    )  # fmt: skip
    task = LocatorTrainable(cfg, 0)
    assert task.scene_counts == {"train": 15, "validation": 4}
    first = task.sample_batch(0)
    assert torch.equal(first["points"], task.sample_batch(0)["points"])  # a pure function of the step
    summary = train_only(task, "locator.", tmp_path / "run")
    assert {"val_x_before_cm", "val_y_after_cm", "val_y_after_p90_cm", "val_near"} <= set(summary["last"])
    learner, _ = load_learner(tmp_path / "run")
    assert learner.locator is not None and learner.locate
    result = P.evaluate_primitives(tmp_path / "run", "pick-place", 1, 1, videos=0, split="validation", locate=False)
    assert result["locate"] is False and "--no-locate" in P.options_label(result)
    body, _ = load_learner(refined_body)
    assert body.locator is None and not body.locate
    with pytest.raises(UserError, match="no receptacle locator"):
        body.locate = True
    # a target locator trains on the picks alone, beside the body with its receptacle locator
    target = LocatorTrainConfig(
        str(tmp_path / "run"), [str(container_scenes / "train.h5")], [str(container_scenes / "validation.h5")],
        dataclasses.replace(small, point="target"), batch_size=4,
    )  # fmt: skip
    task = LocatorTrainable(target, 0)
    picks = int((read_scenes(container_scenes / "train.h5")["descriptor"][:, 16] < 0.5).sum())
    assert task.scene_counts["train"] == picks
    train_only(task, "target_locator.", tmp_path / "target")
    learner, _ = load_learner(tmp_path / "target")
    assert learner.locator is not None and learner.target_locator is not None


def _episode(learner, context, frames, states):
    from ohil.learners import begin_episode

    params = begin_episode(learner, {"context": context})
    return [learner.explain(params, f[None], s[None]) for f, s in zip(frames, states, strict=True)]


def test_a_pick_holds_the_receptacle_where_the_locator_found_it(refined_body):
    """On a pick's first frame the held receptacle is the locator's point put back on the table;
    a push (unless --locate-push: then every frame's), --no-locate and a call without an episode
    memory leave the body's own estimate."""
    from ohil.learners import load_learner
    from ohil.learners.perception import PerceiveActPolicy
    from ohil.models.locator import LocatorConfig

    body, _ = load_learner(refined_body)
    config = dataclasses.replace(body.config, locator=LocatorConfig(crop=8, side=16, passes=1), hold=("receptacle",))
    learner = PerceiveActPolicy(config)
    learner.load_state_dict(body.state_dict(), strict=False)
    learner.eval()
    body.hold = ("receptacle",)
    learner.locator.forward = _constant([3.0, -2.0])
    torch.manual_seed(0)
    h, w = body.image_size
    frames, states = torch.rand(3, 3, h, w), torch.zeros(3, body.config.controller.state_dim)
    pick = torch.zeros(17)
    plain = _episode(body, pick, frames, states)
    outs = _episode(learner, pick, frames, states)
    located = outs[0]["located"]
    torch.testing.assert_close(located["to"], located["from"] + torch.tensor([[3.0, -2.0]]))
    p = learner.perception
    xy = p.back_project(located["to"], torch.zeros(1))[:, :2]
    for out in outs:  # held from the first frame
        torch.testing.assert_close(out["estimate"][:, 3:5], xy)
    assert all("located" not in out for out in outs[1:])
    assert not torch.allclose(outs[0]["action"], plain[0]["action"])
    push = torch.zeros(17)
    push[16] = 1.0
    for a, b in zip(_episode(learner, push, frames, states), _episode(body, push, frames, states), strict=True):
        assert "located" not in a
        torch.testing.assert_close(a["action"], b["action"])
    learner.locate_push = True  # now every push frame's receptacle is located
    assert learner.locate_push
    for out in _episode(learner, push, frames, states):
        located = out["located"]
        torch.testing.assert_close(located["to"], located["from"] + torch.tensor([[3.0, -2.0]]))
        torch.testing.assert_close(out["estimate"][:, 3:5], p.back_project(located["to"], torch.zeros(1))[:, :2])
    learner.locate_push = False
    learner.locate = False
    assert not learner.locate_push
    with pytest.raises(UserError, match="no receptacle locator"):
        body.locate_push = True
    for a, b in zip(_episode(learner, pick, frames, states), plain, strict=True):
        torch.testing.assert_close(a["action"], b["action"])
    learner.locate = True
    batched = learner.explain({"context": pick}, frames, states)  # no memory: every frame its own
    torch.testing.assert_close(batched["action"], body.explain({"context": pick}, frames, states)["action"])


def test_scene_targets_and_a_locator_finds_only_its_own_point(container_scenes):
    from ohil.data.scenes import read_scenes, scene_targets
    from ohil.data.store import task_from_json
    from ohil.learners.perception import PerceiveActConfig
    from ohil.models.locator import LocatorConfig

    targets = scene_targets(container_scenes / "train.h5")
    scenes = read_scenes(container_scenes / "train.h5")
    push = scenes["descriptor"][:, 16] > 0.5
    assert np.isnan(targets[push]).all() and np.isfinite(targets[~push]).all()
    import h5py

    with h5py.File(container_scenes / "train.h5") as f:
        spec = task_from_json(f["data/task"][int(np.nonzero(~push)[0][0])])
    assert targets[~push][0, 2] == pytest.approx(spec.objects[spec.primitives[0].obj].half_size[2])
    with pytest.raises(UserError, match="finds one of"):
        LocatorConfig(point="goal")
    with pytest.raises(UserError, match="must find the target"):
        PerceiveActConfig(target_locator=LocatorConfig(point="receptacle"))


def test_a_pick_holds_its_located_target_until_the_fingers_first_close(refined_body, monkeypatch):
    from ohil.learners import load_learner
    from ohil.learners.perception import PerceiveActPolicy
    from ohil.models.locator import LocatorConfig

    body, _ = load_learner(refined_body)
    config = dataclasses.replace(body.config, target_locator=LocatorConfig(crop=8, side=16, passes=1, point="target"))
    learner = PerceiveActPolicy(config)
    learner.load_state_dict(body.state_dict(), strict=False)
    learner.eval()
    assert learner.locate and learner.locator is None
    learner.target_locator.forward = _constant([2.0, 1.0])
    control = learner.controller.control
    calls = []

    def close_on_third(state, estimate, memory):  # the controller closes the fingers from its third call
        calls.append(1)
        action = control(state, estimate, memory).clone()
        action[:, -1] = 1.0 if len(calls) >= 3 else -1.0
        return action

    monkeypatch.setattr(learner.controller, "control", close_on_third)
    torch.manual_seed(0)
    h, w = body.image_size
    frames, states = torch.rand(5, 3, h, w), torch.zeros(5, body.config.controller.state_dim)
    pick = torch.zeros(17)
    pick[9] = 0.25  # a half height of 2.5 cm
    plain = _episode(body, pick, frames, states)
    outs = _episode(learner, pick, frames, states)
    located = outs[0]["located_target"]
    torch.testing.assert_close(located["to"], located["from"] + torch.tensor([[2.0, 1.0]]))
    p = learner.perception
    held = p.back_project(located["to"], torch.tensor([0.025]))
    for out in outs[:3]:  # held up to and with the frame whose action closes the fingers
        torch.testing.assert_close(out["estimate"][:, :3], held)
    for out, own in zip(outs[3:], plain[3:], strict=True):  # then the perception's own again
        torch.testing.assert_close(out["estimate"][:, :3], own["estimate"][:, :3])
    assert all("located_target" not in out for out in outs[1:])
    push = torch.zeros(17)
    push[16] = 1.0
    for a, b in zip(_episode(learner, push, frames, states), _episode(body, push, frames, states), strict=True):
        torch.testing.assert_close(a["estimate"], b["estimate"])


def test_a_pushes_store_holds_frames_from_within_pushes_where_the_receptacle_then_stands(make_scenes, tmp_path, sim):
    """``--layout pushes``: a push episode gives up to FRAMES_PER_PUSH frames at distinct steps; each
    row's centre is where the pushed receptacle stood at that frame (the expert's push moves it), and
    the episode replays to the same pixels from its recorded task and seed."""
    from ohil.config import get_preset, to_dict
    from ohil.data import store
    from ohil.data.scenes import FRAMES_PER_PUSH, push_frames, read_scenes

    assert make_scenes(tmp_path / "pushes.h5", 10, layout="pushes")["merged"]
    scenes = read_scenes(tmp_path / "pushes.h5")
    assert scenes["layout"] == "pushes" and len(scenes["image"]) == 10
    assert (scenes["descriptor"][:, 16] == 1.0).all()  # pushes only
    seeds = scenes["seed"].tolist()
    episodes = [s for i, s in enumerate(seeds) if i == 0 or seeds[i - 1] != s]
    assert len(episodes) == 3 and max(seeds.count(s) for s in episodes) == FRAMES_PER_PUSH
    with store.open_store(tmp_path / "pushes.h5", "scenes") as f:
        tasks = [store.task_from_json(t) for t in f["data/task"][()]]
    env = sim.make("push", **{**to_dict(get_preset("tiny").env), "texture_split": "train"})
    rows = [i for i, s in enumerate(seeds) if s == episodes[0]]
    spec = tasks[rows[0]]
    again = [(obs, env.receptacle_xy(spec.primitives[0].receptacle)) for obs in push_frames(env, spec, seeds[0], 4)]
    for i, (obs, centre) in zip(rows, again, strict=True):
        np.testing.assert_array_equal(obs["image"], scenes["image"][i])
        np.testing.assert_allclose(scenes["centre"][i], centre, atol=1e-6)
    hands = scenes["state"][rows, :3]
    assert np.ptp(hands, axis=0).max() > 0.02  # the hand moves between the kept frames
    moved = [np.ptp(scenes["centre"][[i for i, s in enumerate(seeds) if s == e]], axis=0).max() for e in episodes]
    assert max(moved) > 0.005  # somewhere the push has moved its receptacle between kept frames


def test_a_push_locator_trains_on_pushes_and_locates_every_push_frame(
    refined_body, container_scenes, make_scenes, train_only, tmp_path
):
    from ohil.data.scenes import read_scenes
    from ohil.learners import load_learner
    from ohil.models.locator import LocatorConfig
    from ohil.train.locator import LocatorTrainable, LocatorTrainConfig

    assert make_scenes(tmp_path / "pushes.h5", 6, layout="pushes")["merged"]
    cfg = LocatorTrainConfig(
        str(refined_body), [str(tmp_path / "pushes.h5"), str(container_scenes / "train.h5")],
        [str(container_scenes / "validation.h5")], LocatorConfig(crop=8, side=16, filters=8, hidden=16, passes=1, point="pushed"),
        batch_size=4,
    )  # fmt: skip
    task = LocatorTrainable(cfg, 0)
    pushes = int((read_scenes(container_scenes / "train.h5")["descriptor"][:, 16] > 0.5).sum())
    assert task.scene_counts["train"] == 6 + pushes  # the containers store's picks left out
    train_only(task, "push_locator.", tmp_path / "run")
    learner, _ = load_learner(tmp_path / "run")
    assert learner.push_locator is not None and learner.locator is None and learner.locate_push
    learner.eval()
    learner.push_locator.forward = _constant([2.0, -1.0])
    torch.manual_seed(0)
    h, w = learner.image_size
    frames, states = torch.rand(3, 3, h, w), torch.zeros(3, learner.config.controller.state_dim)
    push, pick = torch.zeros(17), torch.zeros(17)
    push[16] = 1.0
    p = learner.perception
    for out in _episode(learner, push, frames, states):  # every frame of a push, from the body's own estimate
        located = out["located"]
        torch.testing.assert_close(located["to"], located["from"] + torch.tensor([[2.0, -1.0]]))
        torch.testing.assert_close(out["estimate"][:, 3:5], p.back_project(located["to"], torch.zeros(1))[:, :2])
    assert all("located" not in out for out in _episode(learner, pick, frames, states))  # never a pick's
    body, _ = load_learner(refined_body)
    frames, states = torch.rand(5, 3, h, w), torch.zeros(5, learner.config.controller.state_dim)
    learner.locate_every = 3  # frames 0 and 3 located; the others the body's own plus the last offset
    own = [out["estimate"][:, 3:5] for out in _episode(body, push, frames, states)]
    outs = _episode(learner, push, frames, states)
    assert ["located" in out for out in outs] == [True, False, False, True, False]
    for i, out in enumerate(outs):
        last = 0 if i < 3 else 3
        offset = outs[last]["estimate"][:, 3:5] - own[last]
        torch.testing.assert_close(out["estimate"][:, 3:5], own[i] + offset)
    with pytest.raises(UserError, match="--locate-every"):
        learner.locate_every = 0
    learner.locate_every = 1
    learner.locate_push = False  # --no-locate-push: the body's own estimates again
    for a, b in zip(_episode(learner, push, frames, states), _episode(body, push, frames, states), strict=True):
        assert "located" not in a
        torch.testing.assert_close(a["action"], b["action"])
