"""Trivial baselines that every quality number stands beside (issue 11).

A gesture model is only worth its PCK when it beats what needs no learning at all:

- ``median`` (:func:`median_baseline`): the speaker's median training pose in every frame. It
  never moves, so its motion scores (BC, diversity, grounding gap) are those of a still body.
- ``retrieval`` (:func:`retrieval_baseline`): for each test window, the real poses of the
  speaker's training window whose speech is nearest — the nearest-neighbour baseline of the
  co-speech gesture literature. It moves like the speaker, but picks gestures by how the
  speech sounds, not by what a model learned of the speaker's grounding.
- ``source`` (in :func:`baseline_scores`): the unadapted source model, i.e. what the agent
  generated before it learned anything of the new speaker.

All take :class:`~personalize.data.experience.Experience` objects: ``train`` the speaker's
training data (what a strategy would learn from), ``test`` its held-out data, scored over the
non-overlapping 64-frame windows of :func:`personalize.evaluation.evaluation_windows`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from personalize.data.audio import AUDIO_FPS
from personalize.data.experience import AUDIO_WINDOW, HOP, WINDOW, Experience
from personalize.data.poses import FPS, PoseStats
from personalize.errors import ConfigError, DataError
from personalize.evaluation import (
    evaluate_model,
    evaluation_windows,
    score_windows,
    truth_scores,
)

if TYPE_CHECKING:
    from personalize.model import GestureModel

__all__ = [
    "BASELINES",
    "baseline_scores",
    "median_baseline",
    "median_pose",
    "retrieval_baseline",
    "retrieval_features",
    "retrieval_indices",
]

BASELINES = ("median", "retrieval", "source")
"""Names of the baselines of :func:`baseline_scores` (plus ``truth``, the real poses)."""

POOL_EDGES = np.round(np.linspace(0, AUDIO_WINDOW, WINDOW + 1)).astype(np.int64)
"""Audio-frame boundaries of the 64 pose steps of a 427-frame window (6 or 7 frames each)."""

FEATURE_EPS = 1e-6
"""Smallest per-band standard deviation used to z-normalize retrieval features."""

CHUNK = 512
"""Training windows compared with the test windows at once (bounds the memory)."""


def _require_poses(train: Experience) -> np.ndarray:
    poses = train.all_poses()
    if len(poses) == 0:
        raise DataError(
            f"experience of {train.speaker!r} has no pose frames; the baselines need the "
            "speaker's training data (its train split)"
        )
    return poses


def median_pose(train: Experience) -> np.ndarray:
    """The speaker's median pose: the per-coordinate median over every training frame.

    Args:
        train: the speaker's training data (every frame of every clip is used).

    Returns:
        ``(52, 2)`` float32 pose in the experience's units (PATS-normalized: joints relative to
        the neck, shoulder 167; joint 0 the median absolute neck position).

    Raises:
        DataError: if ``train`` has no pose frame.
    """
    return np.median(_require_poses(train), axis=0).astype(np.float32)


def median_baseline(train: Experience, test: Experience) -> np.ndarray:
    """The median training pose in every frame of every evaluation window of ``test``.

    Returns:
        ``(N, 64, 52, 2)`` float32 poses, shaped like ``evaluation_windows(test).poses``.

    Raises:
        DataError: if ``train`` has no pose frame or ``test`` no 64-frame window.
    """
    pose = median_pose(train)
    n = len(evaluation_windows(test))
    return np.broadcast_to(pose, (n, WINDOW, *pose.shape)).copy()


# ----------------------------------------------------------------------------- retrieval


def _starts(experience: Experience, hop: int) -> list[tuple[int, int]]:
    """``(clip, start frame)`` of the windows of ``experience.windows(hop=hop)``, in order."""
    return experience._window_starts(WINDOW, hop)  # the definition Experience.windows uses


def _pooled(clip_audio: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """``(n, 64, 64)`` audio of the windows starting at pose frames ``starts``, averaged over
    the audio frames of each of the 64 pose steps (the windows' edge padding included)."""
    a0 = np.array([round(int(s) * AUDIO_FPS / FPS) for s in starts], dtype=np.int64)
    audio = clip_audio.astype(np.float64)
    short = int(a0.max(initial=0)) + AUDIO_WINDOW - len(audio)
    if short > 0:  # as Experience.windows: repeat the last frame past the end of the clip
        audio = np.concatenate([audio, np.repeat(audio[-1:], short, axis=0)])
    cum = np.concatenate([np.zeros((1, audio.shape[1])), np.cumsum(audio, axis=0)])
    idx = a0[:, None] + POOL_EDGES[None, :]
    sums = cum[idx[:, 1:]] - cum[idx[:, :-1]]
    return sums / np.diff(POOL_EDGES)[None, :, None]


def retrieval_features(
    experience: Experience, mean: np.ndarray, std: np.ndarray, hop: int = HOP
) -> np.ndarray:
    """The retrieval features of every ``hop`` window of ``experience``.

    Each window's ``(427, 64)`` log-mel features are z-normalized per band with ``mean`` and
    ``std`` and averaged onto the 64 pose steps (:data:`POOL_EDGES`), then flattened.

    Args:
        experience: the windows' data; only the audio is used (text features never).
        mean: ``(64,)`` per-band mean (the training data's).
        std: ``(64,)`` per-band standard deviation (the training data's).
        hop: window hop in pose frames (5 for training windows, 64 for evaluation windows).

    Returns:
        ``(N, 4096)`` float64 features, in the order of ``experience.windows(hop=hop)``.
    """
    starts = _starts(experience, hop)
    parts = []
    for ci, clip in enumerate(experience.clips):
        mine = np.array([s for c, s in starts if c == ci], dtype=np.int64)
        if len(mine):
            parts.append(((_pooled(clip.audio, mine) - mean) / std).reshape(len(mine), -1))
    if not parts:
        return np.zeros((0, WINDOW * len(mean)))
    return np.concatenate(parts)


def retrieval_indices(train: Experience, test: Experience) -> np.ndarray:
    """For each evaluation window of ``test``, the nearest training window of ``train``.

    Training windows are those of ``train.windows()`` (64 frames, hop 5). The distance is the
    Euclidean distance between :func:`retrieval_features` vectors, with the per-band statistics
    of ``train``'s audio: speech is compared as its loudness/spectrum contour over the window,
    pooled to the 15 fps pose steps. Ties go to the first window.

    Returns:
        ``(N,)`` int64 indices into ``train.windows()``.

    Raises:
        DataError: if ``train`` has no 64-frame window or ``test`` none to score.
    """
    starts = _starts(train, HOP)
    if not starts:
        train.windows()  # raises the DataError that names the longest clip
    mean, std = train.audio_statistics(FEATURE_EPS)
    query = retrieval_features(test, mean, std, hop=WINDOW)
    if len(query) == 0:
        evaluation_windows(test)  # raises the DataError that names the longest clip
    q2 = np.square(query).sum(1)
    best = np.full(len(query), np.inf)
    index = np.zeros(len(query), dtype=np.int64)
    offset = 0
    for ci, clip in enumerate(train.clips):
        mine = np.array([s for c, s in starts if c == ci], dtype=np.int64)
        for k in range(0, len(mine), CHUNK):
            chunk = ((_pooled(clip.audio, mine[k : k + CHUNK]) - mean) / std).reshape(
                len(mine[k : k + CHUNK]), -1
            )
            # ||q - c||² for every (query, candidate) pair at once
            dist = q2[:, None] + np.square(chunk).sum(1)[None, :] - 2.0 * query @ chunk.T
            j = dist.argmin(1)
            d = dist[np.arange(len(query)), j]
            better = d < best
            best[better], index[better] = d[better], offset + k + j[better]
        offset += len(mine)
    return index


def retrieval_baseline(train: Experience, test: Experience) -> np.ndarray:
    """The real poses of the training window nearest in speech, for each test window.

    Returns:
        ``(N, 64, 52, 2)`` float32 poses, shaped like ``evaluation_windows(test).poses``.

    Raises:
        DataError: if ``train`` has no 64-frame window or ``test`` none to score.
    """
    index = retrieval_indices(train, test)
    starts = _starts(train, HOP)
    return np.stack(
        [train.clips[c].poses[s : s + WINDOW] for c, s in (starts[i] for i in index)]
    ).astype(np.float32)


# ----------------------------------------------------------------------------- scores


def baseline_scores(
    train: Experience,
    test: Experience,
    stats: PoseStats | None,
    source: Any = None,
) -> dict[str, dict[str, float]]:
    """The baselines' scores on ``test``, with the same keys as a model's.

    Args:
        train: the speaker's training data (the median pose and the retrieval candidates).
        test: the speaker's held-out data.
        stats: the agent's source statistics, for FID (None: fitted to the truth, or the
            agent's when ``source`` is an agent).
        source: the unadapted source model, optional: an :class:`~personalize.Agent` (then
            :meth:`Agent.source_model` gives the model as pretrained and the style row) or a
            ``(GestureModel, style row)`` pair. For a new speaker the natural "unadapted"
            generator is the pretrained source model with the source speaker's style row (the
            first source speaker's when there are several; with one source speaker that is
            also the row a new speaker starts from).

    Returns:
        ``{"median": scores, "retrieval": scores, "source": scores, "truth": {...}}`` where each
        ``scores`` is what :func:`personalize.evaluation.evaluate_model` returns for a model,
        and ``truth`` holds the motion scores of the real poses
        (:func:`personalize.evaluation.truth_scores`). ``source`` is absent when not given.

    Raises:
        DataError: if ``train`` has no data to build a baseline from or ``test`` no window.
    """
    windows = evaluation_windows(test)
    out = {
        "median": score_windows(median_baseline(train, test), windows, stats),
        "retrieval": score_windows(retrieval_baseline(train, test), windows, stats),
    }
    if source is not None:
        model, row = _source(source, test.speaker)
        source_stats = stats if stats is not None else getattr(source, "stats", None)
        if source_stats is None:
            raise ConfigError("baseline_scores needs stats= to score a (model, row) source")
        out["source"] = evaluate_model(model, source_stats, test, row)
    out["truth"] = truth_scores(test)
    return out


def _source(source: Any, speaker: str) -> tuple[GestureModel, int]:
    """``(model, row)`` of a source given as an Agent or as a pair."""
    if hasattr(source, "source_model"):
        return source.source_model(speaker)
    model, row = source
    return model, int(row)
