"""The competence ladder's lower rungs, the learner registry and the context-only inner step."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ohil.config import BCConfig, DAMLConfig, get_preset
from ohil.data.dataset import PrimitiveDataset
from ohil.experts import run_expert
from ohil.learners import REGISTRY, load_learner
from ohil.learners.conditioned import DESCRIPTOR_DIM, task_descriptor
from ohil.meta.adapt import AdaptConfig, Demo, adapt
from ohil.models.policy import AdaptationLoss, AdaptationLossConfig, DAMLPolicy, PolicyConfig
from ohil.train.loop import LoopConfig, train


def test_registry_holds_every_learner_kind():
    load_learner  # noqa: B018 (imported for the side effect below)
    from ohil.learners import _ensure_registered

    _ensure_registered()
    assert {"daml", "lstm", "oracle-state", "conditioned"} <= set(REGISTRY)


def test_privileged_state_names_the_target_and_where_it_goes(sim):
    env = sim.make("pick-place")
    env.reset(seed=3)
    p = env.task.primitives[0]
    v = env.privileged_state()
    np.testing.assert_allclose(v[:3], env.object_pos(p.obj), atol=1e-6)
    np.testing.assert_allclose(v[3:5], env.receptacle_xy(p.receptacle), atol=1e-6)
    np.testing.assert_allclose(v[5:7], env.receptacle_xy(p.receptacle), atol=1e-6)
    assert v[7] == 0.0
    env = sim.make("push")
    env.reset(seed=3)
    v = env.privileged_state()
    assert v[7] == 1.0 and np.all(v[:3] == 0)
    env.close()


def test_descriptor_tells_the_target_apart_and_ignores_the_placement(sim):
    rng = np.random.default_rng(0)
    spec = sim.ENVS["pick-place"](rng, "test")
    d = task_descriptor(spec)
    assert d.shape == (DESCRIPTOR_DIM,) and np.all(np.isfinite(d))
    # The same objects with another target: another descriptor (unless the two look alike).
    other = next(i for i in range(len(spec.objects)) if i != spec.primitives[0].obj)
    import dataclasses

    swapped = dataclasses.replace(
        spec, primitives=(dataclasses.replace(spec.primitives[0], obj=other),) + spec.primitives[1:]
    )
    assert not np.allclose(task_descriptor(swapped), d)
    # It is a function of the task alone: two placements of one task give one descriptor.
    env = sim.make("pick-place")
    env.reset(seed=1, options={"task": spec})
    a = task_descriptor(env.task)
    env.reset(seed=2, options={"task": spec})
    np.testing.assert_array_equal(a, task_descriptor(env.task))
    env.close()


def _fit(trainable, tmp_path, steps=40):
    loop = LoopConfig(steps=steps, lr=3e-3, eval_every=steps, seed=0)
    return train(trainable, loop, tmp_path / "run")


def test_oracle_state_bc_fits_the_robot_demos(tiny, tmp_path):
    """The oracle rung learns: its BC loss on the training frames falls well below the first."""
    from ohil.train.bc import OracleTrainable

    task = OracleTrainable(PrimitiveDataset(tiny), BCConfig(steps=150, batch_size=64, eval_every=150, shift=0), 0)
    first = float(task.loss(task.model, task.sample_batch(0))[0])
    _fit(task, tmp_path, steps=150)
    batch = task.train_frames.take(np.arange(len(task.train_frames)))
    with torch.no_grad():
        final = float(task.loss(task.model, batch)[0])
    assert final < 0.5 * first
    learner, ckpt = load_learner(tmp_path / "run")
    assert learner.kind == "oracle-state" and learner.reads == {"privileged_state"}
    assert ckpt["config"]["task"]["env_config"]["camera"] == "far"


def test_grip_clock_counts_the_commands_that_kept_the_grip():
    """The clock before each frame: 0 at the first, 1 just after the grip changed, then +1 a frame."""
    from ohil.learners.oracle import grip_runs

    grips = np.array([-1, -1, 1, 1, 1, -1, -1], np.float32)
    actions = np.c_[np.zeros((len(grips), 3), np.float32), grips]
    np.testing.assert_array_equal(grip_runs(actions), [0, 1, 2, 1, 2, 3, 1])
    assert grip_runs(actions[:1]).tolist() == [0]


def test_a_clock_controller_reads_its_own_commands_in_a_rollout_and_in_a_pass():
    """A rollout (an episode memory, a frame per call) and an open-loop pass (the frames as one
    episode) feed the controller the same clocks, and those are grip_runs of its own actions;
    a fresh episode starts at 0; a call with neither clock nor memory is refused."""
    from ohil.errors import UserError
    from ohil.learners import begin_episode
    from ohil.learners.oracle import OracleConfig, OracleStatePolicy, grip_runs

    torch.manual_seed(0)
    policy = OracleStatePolicy(OracleConfig(clock=8, hidden=16, layers=1))
    with torch.no_grad():  # the grip follows the clock, so the commands change as it counts
        policy.net[-1].weight.zero_()
        policy.net[-1].weight[-1, -1] = -20.0
        policy.net[-1].bias[-1] = 5.0
    n = 12
    states, privileged = torch.rand(n, 4), torch.rand(n, 8)
    seen = []
    predict = policy.predict

    def recording(s, p, c=None):
        seen.append(None if c is None else c.flatten().tolist())
        return predict(s, p, c)

    policy.predict = recording
    episode = begin_episode(policy, policy.adapt_to(None))
    stepped = torch.cat([policy.act(episode, None, states[t : t + 1], privileged[t : t + 1]) for t in range(n)])
    clocks = [c[0] for c in seen]
    assert clocks == grip_runs(stepped.numpy()).tolist() and len(set(np.sign(stepped[:, -1].tolist()))) == 2
    seen.clear()
    passed = policy.act(policy.adapt_to(None), None, states, privileged)
    torch.testing.assert_close(passed, stepped)
    assert [c[0] for c in seen] == clocks
    fresh = begin_episode(policy, policy.adapt_to(None))
    seen.clear()
    policy.act(fresh, None, states[:1], privileged[:1])
    assert seen == [[0.0]]
    del policy.predict
    with pytest.raises(UserError, match="grip clock"):
        policy(states, privileged)
    old = OracleStatePolicy(OracleConfig())  # no clock, as checkpoints before it: one batch, no clock read
    assert old.act({}, None, states, privileged).shape == (n, 4)


def test_a_chunking_controller_acts_on_the_temporal_ensemble_of_its_chunks():
    """Each step's action is the weighted mean (exp(-decay * i), i = 0 the oldest) of what the
    last `chunk` predictions said for that step; a rollout and an open-loop pass agree; a fresh
    episode starts with no chunks; one-action targets are refused."""
    from ohil.errors import UserError
    from ohil.learners import begin_episode
    from ohil.learners.oracle import OracleConfig, OracleStatePolicy

    k, decay, n = 3, 0.5, 6
    policy = OracleStatePolicy(OracleConfig(chunk=k, chunk_decay=decay, hidden=8, layers=1))
    calls = []

    def predict(state, privileged, clock=None):  # frame t predicts 10 * t + j for step t + j
        t = len(calls)
        calls.append(t)
        return (10.0 * t + torch.arange(k, dtype=torch.float32))[None, :, None].expand(1, k, 4) / 100

    policy.predict = predict
    episode = begin_episode(policy, policy.adapt_to(None))
    states, privileged = torch.zeros(n, 4), torch.zeros(n, 8)
    stepped = torch.cat([policy.act(episode, None, states[t : t + 1], privileged[t : t + 1]) for t in range(n)])
    for t in range(n):
        said = [(10.0 * s + (t - s)) / 100 for s in range(max(0, t - k + 1), t + 1)]  # oldest first
        w = np.exp(-decay * np.arange(len(said)))
        np.testing.assert_allclose(stepped[t, 0].item(), (w * said).sum() / w.sum(), rtol=1e-5)
    calls.clear()
    torch.testing.assert_close(policy.act(policy.adapt_to(None), None, states, privileged), stepped)
    calls.clear()
    fresh = begin_episode(policy, policy.adapt_to(None))
    np.testing.assert_allclose(policy.act(fresh, None, states[:1], privileged[:1])[0, 0].item(), 0.0)
    del policy.predict
    with pytest.raises(UserError, match="chunks of 3"):
        policy.loss(states, privileged, torch.zeros(n, 4))


def test_frames_give_each_frame_its_demos_next_actions(tiny):
    """`Frames.chunk`: a frame's targets are its own action and its demo's next ones, masked
    (and the last action repeated) past the demo's end, never the next demo's."""
    from ohil.train.bc import Frames

    frames = Frames(PrimitiveDataset(tiny), "train", images=False)
    frames.chunk = 4
    a = frames.arrays
    last = int(np.nonzero(a["demo"] == 0)[0][-1])
    batch = frames.take(np.array([0, last - 1, last]))
    np.testing.assert_array_equal(batch["action_chunk"][0], a["action"][0:4])
    np.testing.assert_array_equal(batch["chunk_mask"][1], [True, True, False, False])
    np.testing.assert_array_equal(batch["action_chunk"][1, 2:], a["action"][[last, last]])
    assert batch["chunk_mask"][2].tolist() == [True, False, False, False]
    frames.chunk = 1
    assert "action_chunk" not in frames.take(np.array([0]))


def test_a_chunking_oracle_trains_and_loads(tiny, tmp_path):
    from ohil.train.bc import OracleTrainable

    task = OracleTrainable(PrimitiveDataset(tiny), BCConfig(steps=4, batch_size=16, eval_every=4, shift=0), 0, chunk=5)
    assert task.sample_batch(0)["action_chunk"].shape == (16, 5, 4)
    _fit(task, tmp_path, steps=4)
    learner, _ = load_learner(tmp_path / "run")
    assert learner.config.chunk == 5 and learner.predict(torch.zeros(2, 4), torch.zeros(2, 8)).shape == (2, 5, 4)


def test_oracle_state_with_a_clock_trains_on_the_demos_clocks(tiny, tmp_path):
    """`--clock`: the batches carry each frame's clock (grip_runs of its demo) and the run's
    checkpoint builds a clock controller."""
    from ohil.learners.oracle import grip_runs
    from ohil.train.bc import OracleTrainable

    dataset = PrimitiveDataset(tiny)
    task = OracleTrainable(dataset, BCConfig(steps=4, batch_size=16, eval_every=4, shift=0), 0, clock=10)
    frames = task.train_frames.arrays
    first = frames["demo"] == 0
    np.testing.assert_array_equal(frames["grip_run"][first], grip_runs(frames["action"][first]))
    assert frames["grip_run"].max() > 1
    _fit(task, tmp_path, steps=4)
    learner, _ = load_learner(tmp_path / "run")
    assert learner.config.clock == 10


def test_conditioned_rung_trains_and_reads_its_descriptor(tiny, tmp_path):
    from ohil.train.bc import ConditionedTrainable

    task = ConditionedTrainable(PrimitiveDataset(tiny), BCConfig(steps=4, batch_size=8, eval_every=2), 0)
    summary = _fit(task, tmp_path, steps=4)
    assert summary["finished"] and np.isfinite(summary["best_val_loss"])
    learner, _ = load_learner(tmp_path / "run")
    spec = json.loads(PrimitiveDataset(tiny).file["data"]["demo_000002"].attrs["task"])
    from ohil.data import store

    told = learner.adapt_to(None, task_descriptor(store.task_from_json(json.dumps(spec))))
    np.testing.assert_allclose(told["context"].numpy(), task_descriptor(store.task_from_json(json.dumps(spec))))
    image, state = torch.rand(2, 3, 32, 32), torch.rand(2, 4)
    a, b = learner.act(told, image, state), learner.act(learner.unadapted(), image, state)
    assert a.shape == (2, 4) and not torch.allclose(a, b), "the descriptor must change the actions"
    with pytest.raises(ValueError, match="told the task"):
        learner.adapt_to(None, None)


def test_context_only_inner_step_changes_the_context_alone():
    cfg = PolicyConfig(
        image_size=(16, 16), context_dim=DESCRIPTOR_DIM, bias_channels=4, context_param=True, strides=(2, 2, 1, 1)
    )
    policy = DAMLPolicy(cfg)
    loss = AdaptationLoss(AdaptationLossConfig("bc"), cfg)
    theta = dict(policy.named_parameters())
    demo = Demo(torch.rand(5, 3, 16, 16), torch.rand(5, 4), torch.rand(5, 4))
    out = adapt(policy, loss, theta, {}, demo, AdaptConfig(alpha=1.0, steps=2, only=("context",)))
    changed = {k for k in theta if not torch.equal(out[k], theta[k])}
    assert changed == {"context"}
    # The same step with every weight adapted moves the conv weights too.
    out = adapt(policy, loss, theta, {}, demo, AdaptConfig(alpha=0.1, steps=1))
    assert not torch.equal(out["convs.0.weight"], theta["convs.0.weight"])


def test_daml_context_mode_warm_starts_from_the_conditioned_rung(tiny, tmp_path):
    from ohil.train.bc import ConditionedTrainable
    from ohil.train.daml import DAMLTrainable

    rung = ConditionedTrainable(PrimitiveDataset(tiny), BCConfig(steps=2, batch_size=8, eval_every=2), 0)
    _fit(rung, tmp_path, steps=2)
    cfg = DAMLConfig(
        steps=2,
        meta_batch=2,
        frames=4,
        eval_every=2,
        inner_loss="bc",
        adapt="context",
        warm_start=str(tmp_path / "run"),
        conv_strides=(2, 2, 1, 1),
        alpha=1.0,
    )
    task = DAMLTrainable(PrimitiveDataset(tiny), "robot", cfg, 0)
    src = rung.model.policy.state_dict()
    assert {k for k in src if "pose_head" not in k} <= set(task.model.policy.state_dict())
    for k, v in src.items():
        if "pose_head" not in k:  # the rung's auxiliary position heads are not DAML's pose heads
            torch.testing.assert_close(task.model.policy.state_dict()[k], v)
    assert task.model.config.adapt.only == ("context",)
    assert not torch.all(task.model.policy.context == 0), "the context starts at the training tasks' mean"
    with pytest.raises(ValueError, match="warm_start needs adapt = context"):
        DAMLConfig(warm_start="x")


def test_get_preset_is_a_deep_copy():
    get_preset("default").daml.steps = 1
    get_preset("default").env.image_size = (16, 16)
    assert get_preset("default").daml.steps == 6000
    assert get_preset("default").env.image_size == (64, 64)


def test_evaluations_take_the_env_from_the_records_and_refuse_a_mismatch():
    from ohil.evaluate.primitives import env_options
    from ohil.evaluate.rollout import matching_env_options
    from ohil.train.loop import CheckpointError

    far = {"image_size": [64, 64], "camera": "far", "frame_skip": 10, "action_scale": 0.035, "embodiment": "robot"}
    ckpt = {"path": "run/best.pt", "config": {"task": {"env_config": {**far, "camera": "front"}}}}
    opts = env_options(ckpt, "test")
    assert opts["camera"] == "front" and opts["texture_split"] == "test" and "embodiment" not in opts
    with pytest.raises(ValueError, match="camera = front but data.h5 was made with camera = far"):
        matching_env_options(far, {"run/best.pt": ckpt["config"]["task"]["env_config"]}, "data.h5")
    assert matching_env_options(far, {"a": dict(far)}, "data.h5")["camera"] == "far"
    # Render once and resize: a phase predictor (named in `resized`) may read a larger render of the
    # same aspect; a policy may not, nor may anything read a smaller or a differently shaped one.
    big = {**far, "image_size": [128, 128]}
    assert matching_env_options(big, {"phase.pt": dict(far)}, "d.h5", resized={"phase.pt"})["image_size"] == [128, 128]
    with pytest.raises(ValueError, match=r"image_size = \[64, 64\] but d.h5 was made with image_size = \[128, 128\]"):
        matching_env_options(big, {"policy.pt": dict(far), "phase.pt": dict(far)}, "d.h5", resized={"phase.pt"})
    for render in ([32, 32], [128, 96]):
        with pytest.raises(ValueError, match="image_size"):
            matching_env_options({**far, "image_size": render}, {"phase.pt": dict(far)}, "d.h5", resized={"phase.pt"})
    with pytest.raises(CheckpointError, match="records no env config"):
        env_options({"path": "old.pt", "config": {"task": {}}}, "test")


def test_a_finished_rung_extends_with_more_steps(tiny, tmp_path):
    """``--steps N --resume`` continues a finished run (the recorded step count follows);
    any other changed setting is still refused."""
    import dataclasses

    from ohil.train.bc import OracleTrainable
    from ohil.train.loop import CheckpointError

    cfg = BCConfig(steps=2, batch_size=8, eval_every=2, shift=0)
    train(OracleTrainable(PrimitiveDataset(tiny), cfg, 0), LoopConfig(steps=2, eval_every=2), tmp_path / "run")
    longer = OracleTrainable(PrimitiveDataset(tiny), dataclasses.replace(cfg, steps=4), 0)
    assert train(longer, LoopConfig(steps=4, eval_every=2), tmp_path / "run", resume=True)["steps"] == 4
    other = OracleTrainable(PrimitiveDataset(tiny), dataclasses.replace(cfg, steps=6, batch_size=16), 0)
    with pytest.raises(CheckpointError, match=r"another configuration \(bc.batch_size\)"):
        train(other, LoopConfig(steps=6, eval_every=2), tmp_path / "run", resume=True)


def test_the_release_point_is_the_free_spot_the_expert_drops_on(sim):
    """A bin with objects already in it: ``privileged_state(release=True)`` names the quadrant
    spot the expert drops on, clear of them, held for the whole pick; without it, the centre."""
    env = sim.make("pick-place")
    seed = next(
        s for s in range(50) if env.reset(seed=s) and env.task.preplaced and env.task.primitives[0].receptacle == "bin"
    )
    spec = env.task
    env.reset(seed=seed, options={"task": spec})  # the placement the expert's episode starts from
    p = spec.primitives[0]
    centre = env.receptacle_xy("bin")
    np.testing.assert_allclose(env.privileged_state()[3:7], np.r_[centre, centre], atol=1e-6)
    point = env.privileged_state(release=True)[3:5]
    np.testing.assert_allclose(env.privileged_state(release=True)[5:7], point)
    inside = [env.object_pos(i)[:2] for i in env.task.preplaced]
    assert min(np.linalg.norm(point - q) for q in inside) > 0.06
    ep = run_expert(env, seed, options={"task": spec}, render=False, release=True)
    assert ep.success
    np.testing.assert_allclose(ep.privileged[:, 3:5], np.repeat(point[None], len(ep.privileged), 0), atol=1e-6)
    assert np.linalg.norm(env.object_pos(p.obj)[:2] - point) < 0.03  # where the object came to rest
    env.close()


def test_frames_give_picks_their_release_point_from_the_demos_placement(tiny):
    """``Frames(release=True)``: every pick frame's receptacle and goal are the demo's release
    point, set up again from its placement (the object's resting place at the demo's end); push
    frames are unchanged."""
    from ohil.train.bc import Frames, release_points

    dataset = PrimitiveDataset(tiny)
    plain = Frames(dataset, "train", images=False).arrays
    frames = Frames(dataset, "train", images=False, release=True)
    points = release_points(dataset, frames.names)
    a = frames.arrays
    picks = np.nonzero(~np.isnan(points[:, 0]))[0]
    assert len(picks) and len(picks) < len(points)
    for j in range(len(points)):
        rows = a["demo"] == j
        if j in picks:
            assert np.all(a["privileged"][rows, 3:5] == points[j]) and np.all(a["privileged"][rows, 5:7] == points[j])
            assert np.linalg.norm(a["privileged"][rows][-1, :2] - points[j]) < 0.03
        else:
            np.testing.assert_array_equal(a["privileged"][rows], plain["privileged"][rows])
    np.testing.assert_array_equal(a["privileged"][:, :3], plain["privileged"][:, :3])
    # the store records each pick demo's point at generation; setting the scenes up again agrees
    stored = [dataset.file["data"][frames.names[j]].attrs.get("release_point") for j in range(len(points))]
    assert all((s is not None) == (j in picks) for j, s in enumerate(stored))
    np.testing.assert_array_equal(release_points(dataset, frames.names, recompute=True), points)


def test_a_release_point_oracle_trains_loads_and_is_fed_the_release_point(tiny, tmp_path, sim):
    from ohil.evaluate.primitives import _privileged
    from ohil.train.bc import OracleTrainable

    dataset = PrimitiveDataset(tiny)
    task = OracleTrainable(dataset, BCConfig(steps=4, batch_size=16, eval_every=4, shift=0), 0, release_point=True)
    _fit(task, tmp_path, steps=4)
    learner, _ = load_learner(tmp_path / "run")
    assert learner.release_point
    env = sim.make("pick-place")
    env.reset(seed=0)
    np.testing.assert_array_equal(_privileged(learner, env), env.privileged_state(release=True))
    old, _ = load_learner(tmp_path / "run")
    old.config.release_point = False  # as a checkpoint made before the option
    np.testing.assert_array_equal(_privileged(old, env), env.privileged_state())
    env.close()
