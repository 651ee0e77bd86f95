import numpy as np
import pytest

from ohil.experts import Expert, run_expert
from ohil.experts.plan import Plan, Stage, move_steps
from ohil.sim import ENVS


@pytest.mark.parametrize("embodiment", ["robot", "demonstrator"])
@pytest.mark.parametrize("name", list(ENVS))
def test_experts_succeed(sim, name, embodiment):
    env = sim.make(name, embodiment=embodiment)
    for seed in range(3):
        ep = run_expert(env, seed=seed, render=False)
        assert ep.success, f"{name}/{embodiment} expert failed on seed {seed}: {ep.info}"
        assert len(ep.boundaries) == len(env.task.primitives)
    env.close()


def test_expert_succeeds_on_held_out_textures(sim):
    env = sim.make("order-fulfillment-2", texture_split="test")
    assert all(run_expert(env, seed=s, render=False).success for s in range(2))


def test_expert_steps_carry_the_ground_truth_phase_and_the_env_does_not(sim):
    env = sim.make("push")
    obs, info = env.reset(seed=0)
    expert = Expert(env, seed=0)
    phases = []
    while not expert.done:
        action, step = expert.act()
        obs, _, _, _, info = env.step(action)
        assert "phase" not in info  # the env knows nothing of experts
        phases.append(step.phase)
    assert phases[-1] == 1.0 and np.allclose(phases, np.arange(1, len(phases) + 1) / len(phases))


def test_phase_labels_are_t_over_T(sim):
    env = sim.make("order-fulfillment-1", embodiment="demonstrator")
    ep = run_expert(env, seed=4, render=True)
    assert len(ep.images) == len(ep.phases) == len(ep.actions)
    for start, end in ep.boundaries:
        T = end - start
        np.testing.assert_allclose(ep.phases[start:end], np.arange(1, T + 1) / T, rtol=1e-6)
    assert np.all(np.abs(ep.actions) <= 1.0)


def _lengths(sim, name: str, embodiment: str, seeds: range) -> np.ndarray:
    env = sim.make(name, embodiment=embodiment)
    return np.array([len(run_expert(env, seed=s, render=False).actions) for s in seeds])


def test_demonstrator_is_slower_than_the_robot(sim):
    """The demonstrator's primitives last ~1.3x the robot's on average (its own pace)."""
    robot = _lengths(sim, "pick-place", "robot", range(20))
    demo = _lengths(sim, "pick-place", "demonstrator", range(20))
    assert 1.1 < demo.mean() / robot.mean() < 1.6


@pytest.mark.parametrize("name", ["pick-place", "push"])
def test_robot_pace_varies_as_much_as_the_demonstrators(sim, name):
    """The spread (std / mean) of the robot's primitive durations is the demonstrator's,
    within 30%: time alone must not segment a robot video better than a demonstrator's.
    The steady robot of the first sessions had 0.11 against 0.17 on pick & place."""
    robot = _lengths(sim, name, "robot", range(40))
    demo = _lengths(sim, name, "demonstrator", range(40))
    cv_robot, cv_demo = robot.std() / robot.mean(), demo.std() / demo.mean()
    assert abs(cv_robot / cv_demo - 1) < 0.3, (cv_robot, cv_demo)


def test_plan_length_is_known_in_advance():
    a, b = np.zeros(3), np.array([0.1, 0, 0])
    steps = move_steps(0.1, 1.0, 0.02)
    plan = Plan([Stage("move", a, b, steps, -1.0), Stage("hold", b, b, 3, 1.0)], action_scale=0.02)
    pos, phases = a.copy(), []
    while not plan.done:
        action, phase, _ = plan.act(pos)
        assert np.all(np.abs(action[:3]) <= 1.0 + 1e-9)
        pos = pos + action[:3] * 0.02
        phases.append(phase)
    assert len(phases) == plan.length == steps + 3
    np.testing.assert_allclose(pos, b, atol=1e-9)
    assert phases[-1] == 1.0


def test_expert_needs_a_reset_env(sim):
    env = sim.make("push")
    with pytest.raises(RuntimeError, match="reset"):
        Expert(env)


def record_executed(env) -> list:
    """The actions ``env`` executes from now on, appended to the returned list."""
    executed, step = [], env.step

    def recording_step(action, *args, **kwargs):
        executed.append(np.asarray(action).copy())
        return step(action, *args, **kwargs)

    env.step = recording_step
    return executed


def test_a_perturbed_expert_records_its_corrections_not_the_noise(sim):
    """DART: the env executes action + noise, the episode records the expert's action, and
    the expert steers the hand back, so the plan's end is reached all the same."""
    env = sim.make("pick-place")
    executed = record_executed(env)
    clean = run_expert(env, seed=2, render=False)
    clean_end = env.hand_target().copy()
    executed.clear()
    noisy = run_expert(env, seed=2, render=False, perturb=0.3)
    noisy_end = env.hand_target().copy()
    assert clean.success and noisy.success
    sent = np.asarray(executed)
    assert np.abs(sent[:, :3] - noisy.actions[:, :3]).max() > 0.1, "the noise was not executed"
    np.testing.assert_array_equal(sent[:, 3], noisy.actions[:, 3])  # the gripper is not perturbed
    # Without the corrections the noise would add up along the way; with them the hand ends
    # where the plan ends, to within one step's noise.
    drift = np.abs(np.cumsum(sent[:, :3] - noisy.actions[:, :3], axis=0)).max() * env.config.action_scale
    assert drift > 0.02 and np.linalg.norm(noisy_end - clean_end) < 0.015, (drift, noisy_end - clean_end)
    again = run_expert(env, seed=2, render=False, perturb=0.3)
    np.testing.assert_array_equal(again.actions, noisy.actions)  # the noise is seeded


@pytest.mark.parametrize("grip", ["open", "closed"])
def test_a_dropping_expert_goes_back_for_its_object(sim, grip):
    """``drop``: the env executes an open grip for a few steps of the carry while the episode
    records the expert's own action (hold on); the object falls, the hand waits, still (its
    fingers parted, or closed again on nothing with ``drop_grip="closed"``), and the expert plans
    the pick again from where the object lies, lifts it again and finishes. The phase still rises
    to 1; the same seed gives the same episode; ``drop=0`` is the expert of old."""
    from ohil.experts import DROP_OPEN_STEPS

    env = sim.make("pick-place")
    executed = record_executed(env)
    for seed in range(6):
        executed.clear()
        ep = run_expert(env, seed=seed, render=False, drop=1.0, drop_grip=grip)
        if ep.success:
            break
    assert ep.success, "the expert recovered from none of six drops"
    assert ep.info["dropped"] == 1
    sent = np.asarray(executed)
    forced = np.nonzero((sent[:, 3] < 0) & (ep.actions[:, 3] > 0))[0]
    assert len(forced) == DROP_OPEN_STEPS and np.all(np.diff(forced) == 1), forced  # one drop, labelled "hold on"
    z = ep.privileged[:, 2]
    rest = z[0]
    assert z[forced[0]] > rest + 0.03, "the drop came before the object was carried"
    down = forced[0] + np.nonzero(z[forced[0] :] < rest + 0.012)[0][0]
    assert z[down:].max() > rest + 0.03, "the object was never lifted again"
    wait_grip = -1.0 if grip == "open" else 1.0
    after = forced[-1] + 1
    still = np.all(sent[after:, :3] == 0, axis=1) & (sent[after:, 3] == wait_grip)
    waited = int(np.argmin(still))  # the hand stays still while the object settles, from the drop on
    assert waited >= 2, still[:5]
    assert z[after + waited - 1] < rest + 0.012, "the object is not on the table at the wait's end (caught again?)"
    assert np.all(np.diff(ep.phases) >= 0) and ep.phases[-1] == pytest.approx(1.0)
    again = run_expert(env, seed=seed, render=False, drop=1.0, drop_grip=grip)
    np.testing.assert_array_equal(again.actions, ep.actions)
    np.testing.assert_array_equal(
        run_expert(env, seed=seed, render=False, drop=0.0).actions, run_expert(env, seed=seed, render=False).actions
    )
    push = sim.make("push")
    assert run_expert(push, seed=0, render=False, drop=1.0).info["dropped"] == 0  # a push has nothing to drop
    with pytest.raises(ValueError, match="drop_grip"):
        run_expert(env, seed=seed, render=False, drop=1.0, drop_grip="loose")
