import numpy as np
import pytest

from conftest import CountingPhase
from ohil.segment import segment, segments_from_phases


def _ramp(*lengths):
    return np.concatenate([np.arange(1, n + 1) / n for n in lengths])


def test_clean_curve_gives_true_segments():
    assert segments_from_phases(_ramp(10, 20, 5)) == [(0, 10), (10, 30), (30, 35)]


def test_noisy_curve():
    rng = np.random.default_rng(0)
    noisy = np.clip(0.9 * _ramp(30, 40) + rng.normal(0, 0.03, 70), 0, 0.96)
    noisy[29], noisy[69] = 1.0, 1.0
    assert segments_from_phases(noisy, eps=0.03) == [(0, 30), (30, 70)]


def test_never_crossing_is_one_segment_and_tail_is_kept():
    assert segments_from_phases(np.full(12, 0.5)) == [(0, 12)]
    assert segments_from_phases(np.r_[_ramp(10), np.full(4, 0.3)]) == [(0, 10), (10, 14)]


def test_crossing_at_the_first_frame():
    assert segments_from_phases([1.0, 0.2, 0.99]) == [(0, 1), (1, 3)]


def test_predictor_is_reset_after_each_segment():
    p = CountingPhase(8)
    result = segment(p, range(20))
    assert result.segments == [(0, 8), (8, 16), (16, 20)] and p.resets == 3
    assert result.boundaries == [8, 16]


def test_empty_video_and_bad_eps():
    with pytest.raises(ValueError, match="empty"):
        segment(CountingPhase(5), [])
    with pytest.raises(ValueError, match="eps"):
        segment(CountingPhase(5), range(3), eps=1.5)


@pytest.mark.parametrize("min_tail", [1, 2, 3, 5])
@pytest.mark.parametrize("phases", [[0.5, 1.0, 0.2, 0.4], [0.5, 1.0, 0.3, 1.0], [1.0, 0.1], [0.2, 0.3, 0.4]])
def test_min_tail_after_the_fact_equals_segmenting_with_it(phases, min_tail):
    from ohil.segment import with_min_tail

    class Replay:
        def __init__(self):
            self.t = 0

        def reset(self):
            pass

        def step(self, frame):
            self.t += 1
            return phases[self.t - 1]

    direct = segment(Replay(), range(len(phases)), 0.03, min_tail=min_tail).segments
    assert with_min_tail(segment(Replay(), range(len(phases)), 0.03), min_tail) == direct
