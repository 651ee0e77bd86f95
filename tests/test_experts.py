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


def test_info_carries_the_ground_truth_phase_of_expert_steps(sim):
    env = sim.make("push")
    obs, info = env.reset(seed=0)
    assert info["phase"] is None
    expert = Expert(env, seed=0)
    phases = []
    while not expert.done:
        action, step = expert.act()
        obs, _, _, _, info = env.step(action)
        assert info["phase"] == step.phase
        phases.append(info["phase"])
    assert phases[-1] == 1.0
    _, _, _, _, info = env.step(np.zeros(4))
    assert info["phase"] is None  # not an expert step


def test_phase_labels_are_t_over_T(sim):
    env = sim.make("order-fulfillment-1", embodiment="demonstrator")
    ep = run_expert(env, seed=4, render=True)
    assert len(ep.images) == len(ep.phases) == len(ep.actions)
    for start, end in ep.boundaries:
        T = end - start
        np.testing.assert_allclose(ep.phases[start:end], np.arange(1, T + 1) / T, rtol=1e-6)
    assert np.all(np.abs(ep.actions) <= 1.0)


def test_demonstrator_differs_in_speed(sim):
    robot = [
        sum(b - a for a, b in run_expert(sim.make("pick-place"), seed=s, render=False).boundaries) for s in range(4)
    ]
    demo_env = sim.make("pick-place", embodiment="demonstrator")
    demo = [sum(b - a for a, b in run_expert(demo_env, seed=s, render=False).boundaries) for s in range(4)]
    assert robot != demo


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
