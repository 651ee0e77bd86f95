"""The scoring that chooses every eps: boundary errors, per-video scores, the grid choice,
and the UVD-style baseline, on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from ohil.evaluate.segmentation import (
    Video,
    boundary_errors,
    choose,
    score_videos,
    time_only_segmenter,
    uvd_boundaries,
)


def _video(segments, label="v"):
    n = segments[-1][1]
    return Video(np.zeros((n, 4, 4, 3), np.uint8), [tuple(s) for s in segments], label)


def test_boundary_errors_pair_in_order_when_the_counts_agree():
    assert boundary_errors([10, 30], [12, 27]) == [2, 3]
    # Nearest matching would pair both true boundaries with 29 (errors 1, 1): in order it is 19 and 1.
    assert boundary_errors([10, 29], [29, 30]) == [19, 1]
    assert boundary_errors([31, 10], [30, 12]) == [2, 1]  # order of the predictions does not matter


def test_boundary_errors_with_other_counts_and_edge_cases():
    assert boundary_errors([10, 20, 30], [19]) == [1]
    assert boundary_errors([], [5, 9]) == [10**6, 10**6]
    assert boundary_errors([4], []) == []


def test_score_videos_counts_and_errors_only_on_right_counts():
    videos = [_video([(0, 10), (10, 25)], "a"), _video([(0, 8), (8, 20), (20, 30)], "b"), _video([(0, 12)], "c")]
    predictions = {"a": [11], "b": [8], "c": []}  # a: right, off by 1; b: one missing; c: right, no boundary
    s = score_videos(lambda v: predictions[v.label], videos)
    assert s["videos"] == 3 and s["right_count_share"] == pytest.approx(2 / 3)
    assert s["mean_boundary_error_frames"] == 1.0 and s["worst_boundary_error_frames"] == 1
    assert [r["right_count"] for r in s["per_video"]] == [True, False, True]
    assert s["per_video"][1]["true"] == [8, 20]


def test_score_videos_with_no_right_count_has_no_error():
    s = score_videos(lambda v: [], [_video([(0, 5), (5, 9)])])
    assert s["right_count_share"] == 0 and s["mean_boundary_error_frames"] is None


def test_choose_prefers_right_counts_then_error_then_grid_order():
    videos = [_video([(0, 10), (10, 20)], "a"), _video([(0, 10), (10, 20)], "b")]
    answers = {
        1: {"a": [10], "b": []},  # half right
        2: {"a": [12], "b": [13]},  # all right, error 2.5
        3: {"a": [11], "b": [10]},  # all right, error 0.5
        4: {"a": [10], "b": [11]},  # all right, error 0.5: tie with 3, later in the grid
    }
    chosen, rows = choose(lambda k: lambda v: answers[k][v.label], [{"k": k} for k in answers], videos)
    assert chosen == {"k": 3}
    assert [r["right_count_share"] for r in rows] == [0.5, 1, 1, 1]
    assert rows[1]["mean_boundary_error_frames"] == 2.5


def test_time_only_segmenter_cuts_at_multiples_of_the_mean_length():
    video = _video([(0, 10), (10, 20), (20, 25)])
    assert time_only_segmenter(10.0)(eps=0.03)(video) == [10, 20]


def _piecewise_embedding(lengths, dim=6, seed=0):
    """Per primitive a path from one point to the next: the distance to a primitive's last
    frame falls monotonically over it, and rises again before it."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(len(lengths) + 1, dim)) * 3
    frames = []
    for k, n in enumerate(lengths):
        for i in range(1, n + 1):
            frames.append(points[k] + (points[k + 1] - points[k]) * i / n)
    return np.array(frames) + 10  # away from the origin (features are L2-normalised)


def test_uvd_finds_the_ends_of_monotone_pieces():
    emb = _piecewise_embedding([12, 20, 9])
    assert uvd_boundaries(emb) == [12, 32]


def test_uvd_min_interval_and_smoothing_ignore_small_wiggles():
    emb = _piecewise_embedding([15, 15])
    noisy = emb + np.random.default_rng(2).normal(0, 0.3, emb.shape)
    assert len(uvd_boundaries(noisy)) > 2  # noise makes spurious local maxima
    assert uvd_boundaries(noisy, smooth=3, min_interval=8) == [15]


def test_the_feature_memo_never_hands_a_new_video_a_freed_ones_features():
    """Suites are loaded one after another: a video freed with its suite may leave its id to the
    next one loaded. The memo keeps every video it has seen, so each new video gets its own
    features (before, one serving-same video was segmented on another suite's features)."""
    from ohil.evaluate.segmentation import FeatureMemo

    class Lengths:  # a stand-in predictor: a video's "features" are its length
        def frame_features(self, frames):
            return np.full(len(frames), len(frames))

    memo = FeatureMemo(Lengths())
    for n in range(10, 60):  # each video dropped before the next is made, as the suites are
        video = _video([(0, n)])
        assert memo(video)[0] == n
        assert memo(video) is memo(video)  # computed once
        del video
