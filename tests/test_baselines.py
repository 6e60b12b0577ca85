"""The trivial baselines (median pose, speech retrieval, source model) and the motion scores of
every score dict, on hand-made experiences with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from personalize import baselines
from personalize.baselines import (
    baseline_scores,
    median_baseline,
    median_pose,
    retrieval_baseline,
    retrieval_features,
    retrieval_indices,
)
from personalize.data.experience import Clip, Experience
from personalize.errors import DataError
from personalize.evaluation import (
    SCORE_KEYS,
    evaluate_model,
    evaluation_windows,
    mismatched_order,
    score_windows,
)


def _clip(frames: int, seed: int, name: str = "") -> Clip:
    """A clip of random audio and moving poses (every window distinct)."""
    rng = np.random.default_rng(seed)
    audio = rng.normal(-5.0, 2.0, (round(frames * 100 / 15), 64)).astype(np.float32)
    poses = rng.normal(0.0, 40.0, (frames, 52, 2)).astype(np.float32)
    return Clip(audio, poses, name=name or f"clip{seed}")


def _exp(*clips: Clip, speaker: str = "spk") -> Experience:
    return Experience(speaker, clips, source="test")


# ----------------------------------------------------------------------------- median


def test_median_pose_is_the_per_coordinate_median_of_every_training_frame():
    poses = np.zeros((5, 52, 2), np.float32)
    poses[:, :, 0] = np.array([3.0, -1.0, 7.0, 2.0, 100.0])[:, None]  # median 3
    poses[:, :, 1] = np.arange(52)[None, :] * np.array([1, 2, 3, 4, 5])[:, None]  # median 3·j
    first = Clip(np.zeros((20, 64), np.float32), poses[:2])
    second = Clip(np.zeros((40, 64), np.float32), poses[2:])
    median = median_pose(_exp(first, second))
    assert median.shape == (52, 2) and median.dtype == np.float32
    np.testing.assert_array_equal(median[:, 0], 3.0)
    np.testing.assert_array_equal(median[:, 1], 3.0 * np.arange(52))


def test_median_baseline_holds_the_median_pose_in_every_evaluation_frame():
    train, test = _exp(_clip(100, 0)), _exp(_clip(200, 1))
    pred = median_baseline(train, test)
    assert pred.shape == evaluation_windows(test).poses.shape == (3, 64, 52, 2)
    np.testing.assert_array_equal(pred, np.broadcast_to(median_pose(train), pred.shape))


# ----------------------------------------------------------------------------- retrieval


def test_retrieval_picks_the_training_window_whose_speech_is_the_test_window_s():
    a, b = _clip(150, 0), _clip(120, 1)
    train = _exp(a, b)  # windows at hop 5: clip a has 18 (starts 0..85), then clip b's
    n_a = a.num_frames - 64 + 1
    n_a = len(range(0, n_a, 5))
    test = _exp(b.crop(20, 84), a.crop(50, 114), a.crop(85, 149))
    index = retrieval_indices(train, test)
    np.testing.assert_array_equal(index, [n_a + 4, 10, 17])
    pred = retrieval_baseline(train, test)
    np.testing.assert_array_equal(pred[0], b.poses[20:84])
    np.testing.assert_array_equal(pred[1], a.poses[50:114])
    np.testing.assert_array_equal(pred[2], train.windows().poses[17])


def test_retrieval_matches_a_brute_force_search_over_experience_windows(monkeypatch):
    train = _exp(_clip(140, 2), _clip(97, 3))
    test = _exp(_clip(200, 4))
    # The brute force: pool every window of Experience.windows, z-normalize, compare all pairs.
    all_audio = np.concatenate([c.audio for c in train.clips]).astype(np.float64)
    mean, std = all_audio.mean(0), all_audio.std(0)
    edges = baselines.POOL_EDGES

    def pooled(audio):
        steps = [audio[:, edges[t] : edges[t + 1]].mean(1) for t in range(64)]
        return ((np.stack(steps, 1) - mean) / std).reshape(len(audio), -1)

    cand = pooled(train.windows().audio.astype(np.float64))
    query = pooled(evaluation_windows(test).audio.astype(np.float64))
    np.testing.assert_allclose(retrieval_features(train, mean, std), cand, rtol=1e-9, atol=1e-9)
    dist = ((query[:, None, :] - cand[None, :, :]) ** 2).sum(-1)
    expected = dist.argmin(1)
    np.testing.assert_array_equal(retrieval_indices(train, test), expected)
    monkeypatch.setattr(baselines, "CHUNK", 3)  # the chunked search finds the same windows
    np.testing.assert_array_equal(retrieval_indices(train, test), expected)


def test_retrieval_ignores_text_and_shapes_follow_the_evaluation_windows():
    train, test = _exp(_clip(130, 5)), _exp(_clip(64 * 4 + 10, 6))
    pred = retrieval_baseline(train, test)
    assert pred.shape == (4, 64, 52, 2) and pred.dtype == np.float32

    def with_text(exp: Experience, seed: int) -> Experience:
        rng = np.random.default_rng(seed)
        return _exp(
            *(Clip(c.audio, c.poses, rng.normal(size=(c.num_frames, 8))) for c in exp.clips)
        )

    np.testing.assert_array_equal(retrieval_baseline(with_text(train, 0), with_text(test, 1)), pred)


# ----------------------------------------------------------------------------- errors


def test_an_empty_training_experience_is_a_clear_data_error():
    empty, test = Experience("nobody", ()), _exp(_clip(100, 0))
    for fn in (median_pose,):
        with pytest.raises(DataError, match="no pose frames"):
            fn(empty)
    for fn in (median_baseline, retrieval_baseline, baseline_scores):
        with pytest.raises(DataError, match="'nobody'"):
            fn(empty, test) if fn is not baseline_scores else fn(empty, test, None)


def test_retrieval_needs_a_whole_training_window_and_a_test_window():
    short = _exp(_clip(40, 0))  # median works from 40 frames, retrieval needs 64
    assert median_pose(short).shape == (52, 2)
    with pytest.raises(DataError, match="no clip of 64 frames"):
        retrieval_indices(short, _exp(_clip(100, 1)))
    with pytest.raises(DataError, match="no clip of 64 frames"):
        retrieval_indices(_exp(_clip(100, 1)), short)


# ----------------------------------------------------------------------------- scores


def test_mismatched_order_is_a_fixed_derangement():
    for n in range(2, 12):
        order = mismatched_order(n)
        assert sorted(order) == list(range(n)) and np.all(order != np.arange(n))
    np.testing.assert_array_equal(mismatched_order(4), [2, 3, 0, 1])
    np.testing.assert_array_equal(mismatched_order(1), [0])


def test_score_windows_grounding_gap_of_a_perfect_and_a_speechless_method():
    windows = evaluation_windows(_exp(_clip(64 * 4, 7)))
    true = windows.poses
    perfect = score_windows(true, windows, None)
    assert set(perfect) == set(SCORE_KEYS)
    assert perfect["pck"] == 1.0 and perfect["diversity"] == pytest.approx(1.0)
    from personalize import metrics

    swapped = metrics.pck(true[mismatched_order(4)], true)
    assert perfect["grounding_pck"] == pytest.approx(1.0 - swapped) and swapped < 1.0
    still = np.broadcast_to(true[0, 0], true.shape).copy()  # one pose: ignores the speech
    scores = score_windows(still, windows, None)
    assert scores["grounding_pck"] == 0.0 and scores["diversity"] == 0.0
    assert scores["bc"] == 0.0  # audio beats but no motion beat


def test_a_single_evaluation_window_has_no_grounding_gap():
    windows = evaluation_windows(_exp(_clip(70, 8)))
    scores = score_windows(windows.poses, windows, None)
    assert np.isnan(scores["grounding_pck"]) and np.isnan(scores["grounding_bc"])


def test_baseline_scores_have_a_model_s_keys_and_score_the_source_model():
    import torch

    from personalize.data.poses import PoseStats
    from personalize.model import GestureModel
    from personalize.model.config import preset_config

    train, test = _exp(_clip(300, 9)), _exp(_clip(64 * 3, 10))
    stats = PoseStats.fit(train.windows().poses)
    torch.manual_seed(0)
    model = GestureModel(preset_config("cpu", num_speakers=1)).eval()
    table = baseline_scores(train, test, stats, source=(model, 0))
    assert list(table) == ["median", "retrieval", "source", "truth"]
    for which in ("median", "retrieval", "source"):
        assert set(table[which]) == set(SCORE_KEYS)
    assert table["source"] == evaluate_model(model, stats, test, 0)
    assert table["median"]["grounding_pck"] == 0.0 and table["median"]["grounding_bc"] == 0.0
    windows = evaluation_windows(test)
    assert (
        table["median"]["pck"] == score_windows(median_baseline(train, test), windows, stats)["pck"]
    )
    assert set(table["truth"]) == {"bc", "grounding_pck", "grounding_bc"}
    assert "source" not in baseline_scores(train, test, stats)
