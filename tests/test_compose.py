"""Algorithm 1 with stand-in components: the switching logic, budgets and the baseline."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CountingPhase
from ohil.compose import compose, sliding_window


class StubEnv:
    """Counts steps and remembers which policy acted; succeeds when asked to."""

    def __init__(self):
        self.actions = []

    def step(self, action):
        self.actions.append(float(action[0]))
        obs = {"image": np.zeros((4, 4, 3), np.uint8)}
        return obs, 0.0, False, False, {"success": len(self.actions) >= 9}


def test_compose_segments_adapts_once_each_and_switches_on_phase():
    env, obs = StubEnv(), {"image": np.zeros((4, 4, 3), np.uint8)}
    adapted = []

    def adapt(start, end):
        adapted.append((start, end))
        return lambda o, k=len(adapted): np.array([k, 0, 0, 0], np.float32)

    demo = [np.zeros((4, 4, 3), np.uint8)] * 12
    robot = CountingPhase(4)
    out = compose(env, obs, demo, CountingPhase(6), robot, adapt, eps=0.03, budget=50)
    assert out.segments == [(0, 6), (6, 12)] and adapted == out.segments
    # The robot predictor sees o_t' .. o_t: 4 frames -> 3 actions per segment, then a switch.
    assert env.actions == [1, 1, 1, 2, 2, 2] and out.switch_steps == [3, 6]
    assert out.switched_by_phase == [True, True] and robot.resets == 2 and out.budget_hits == 0
    assert len(out.frames) == 7


def test_compose_merges_a_short_tail_as_the_demo_predictors_calibration_says():
    """The demo's predictor crosses 1 - eps at frame 6 of 8: a 2-frame tail. With the
    calibrated ``min_tail`` 4 (what the segmentation table scores) it joins the segment
    before, so the robot runs one primitive, not two; an explicit ``min_tail`` wins."""
    env, obs = StubEnv(), {"image": np.zeros((4, 4, 3), np.uint8)}
    demo = [np.zeros((4, 4, 3), np.uint8)] * 8
    calibrated = CountingPhase(6)
    calibrated.min_tail = 4
    adapt = lambda s, e: lambda o: np.zeros(4)  # noqa: E731
    assert compose(env, obs, demo, calibrated, CountingPhase(4), adapt, budget=50).segments == [(0, 8)]
    assert compose(env, obs, demo, CountingPhase(6), CountingPhase(4), adapt, budget=50).segments == [(0, 6), (6, 8)]
    assert compose(env, obs, demo, calibrated, CountingPhase(4), adapt, budget=50, min_tail=1).segments == [
        (0, 6), (6, 8)
    ]  # fmt: skip


def test_budget_stops_a_stuck_policy():
    env, obs = StubEnv(), {"image": np.zeros((4, 4, 3), np.uint8)}
    out = compose(
        env,
        obs,
        [obs["image"]] * 5,
        CountingPhase(5),
        CountingPhase(10**6),
        lambda s, e: lambda o: np.zeros(4),
        budget=7,
    )
    assert out.switch_steps == [7] and out.switched_by_phase == [False] and out.budget_hits == 1


def test_sliding_window_adapts_on_every_window():
    env, obs = StubEnv(), {"image": np.zeros((4, 4, 3), np.uint8)}
    windows = []
    out = sliding_window(
        env, obs, demo_length=10, window=4, adapt=lambda s, e: windows.append((s, e)) or (lambda o: np.zeros(4))
    )
    assert windows == [(t, t + 4) for t in range(7)] and len(env.actions) == 10 and out.success


def test_budget_rule_scales_the_predicted_length_by_the_speed_ratio():
    from ohil.compose import BudgetRule

    rule = BudgetRule(multiple=3.0, speed_ratio=0.8)
    assert rule(10) == 24 and rule(1) == 3 and BudgetRule()(7) == 21
    with pytest.raises(ValueError, match="positive"):
        BudgetRule(multiple=0)


def test_compose_budgets_come_from_the_predicted_segments():
    from ohil.compose import BudgetRule

    env, obs = StubEnv(), {"image": np.zeros((4, 4, 3), np.uint8)}
    out = compose(
        env,
        obs,
        [obs["image"]] * 9,
        CountingPhase(3),  # segments of 3 demo frames
        CountingPhase(10**6),  # never switches: every segment runs to its budget
        lambda s, e: lambda o: np.zeros(4),
        budget=BudgetRule(multiple=2.0, speed_ratio=0.5),
    )
    assert out.segments == [(0, 3), (3, 6), (6, 9)] and out.switch_steps == [3, 6, 9] and out.budget_hits == 3


def test_sliding_window_with_a_budget_runs_the_same_total_at_the_robots_pace():
    from ohil.compose import BudgetRule

    env, obs = StubEnv(), {"image": np.zeros((4, 4, 3), np.uint8)}
    windows = []
    rule = BudgetRule(multiple=2.0, speed_ratio=2.0)  # the robot takes twice as long as the demonstrator
    out = sliding_window(env, obs, 6, 2, lambda s, e: windows.append((s, e)) or (lambda o: np.zeros(4)), budget=rule)
    assert len(env.actions) == rule(6) == 24  # the composition's total for a 6-frame demo
    # Demo time advances half a frame per robot step, up to the last window, which then keeps running.
    assert windows == [(0, 2), (1, 3), (2, 4), (3, 5), (4, 6)] and out.success
