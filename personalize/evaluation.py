"""Scoring a model on held-out data of one speaker (SPEC 6): the agent and benchmark use it.

Every score dict holds the pose scores of :func:`personalize.metrics.evaluate_poses`
(``pck``, ``l1``, ``fid``, ``w1_speed``, ``w1_accel``) and the motion scores of issue 11:

- ``bc``: beat consistency of the generated poses against each window's own audio;
- ``diversity``: the diversity ratio of the generated poses over the true ones;
- ``grounding_pck``, ``grounding_bc``: the grounding gap, the score with the window's own
  speech minus the score with the speech of another window of the same speaker
  (:func:`mismatched_order`), both against the true poses and audio of the window.

The evaluation is deterministic: the windows are the non-overlapping 64-frame windows of
:func:`evaluation_windows`, generation uses no noise, and the mismatched pairing is fixed.
"""

from __future__ import annotations

import numpy as np

from personalize.data.experience import WINDOW, Experience, Windows
from personalize.data.poses import PoseStats
from personalize.inference import generate_for_windows
from personalize.matching import MotionLibrary, match_motion
from personalize.model import GestureModel

POSE_KEYS = ("pck", "l1", "fid", "w1_speed", "w1_accel")
"""Keys of :func:`personalize.metrics.evaluate_poses`, in every score dict (SPEC 6)."""

MOTION_KEYS = ("bc", "diversity", "grounding_pck", "grounding_bc")
"""Keys added by :func:`score_windows` (issue 11); older records may lack them."""

SCORE_KEYS = POSE_KEYS + MOTION_KEYS
"""Every key of a model's score dict."""


def evaluation_windows(experience: Experience):
    """Non-overlapping 64-frame windows: every held-out frame is scored once."""
    return experience.windows(length=WINDOW, hop=WINDOW)


def mismatched_order(n: int) -> np.ndarray:
    """The fixed pairing of the grounding gap: window ``i`` gets the speech of window
    ``(i + n // 2) % n``.

    For ``n >= 2`` no window keeps its own speech (``1 <= n // 2 < n``), and the partner is
    half the evaluation set away, so it comes from another stretch of the speaker's data.

    Args:
        n: number of evaluation windows.

    Returns:
        ``(n,)`` int indices.
    """
    return (np.arange(n) + n // 2) % n


def score_windows(pred: np.ndarray, windows: Windows, stats: PoseStats | None) -> dict[str, float]:
    """Every score of generated poses for evaluation ``windows`` (see the module docstring).

    The grounding gap needs the poses generated from another window's speech. A generator
    makes every window independently from its own inputs (audio, and text when present), so
    the poses generated for window ``i`` from the inputs of window ``k = order[i]`` are
    ``pred[k]``; the gap scores ``pred[order]`` against the true poses (PCK) and the true audio
    (BC) of each window ``i``. A method that ignores speech scores exactly 0.

    Args:
        pred: ``(N, 64, 52, 2)`` poses made for the windows, pose units, 15 fps.
        windows: the evaluation windows (audio ``(N, 427, 64)`` at 100 fps, true poses).
        stats: the agent's source statistics for FID (None: fitted to the truth).

    Returns:
        ``{"pck", "l1", "fid", "w1_speed", "w1_accel", "bc", "diversity", "grounding_pck",
        "grounding_bc"}``; the grounding keys are NaN when there is a single window.
    """
    from personalize import metrics

    true = windows.poses
    scores = metrics.evaluate_poses(pred, true, stats=stats)
    scores["bc"] = float(metrics.beat_consistency_poses(pred, windows.audio))
    scores["diversity"] = float(metrics.diversity_ratio(pred, true))
    scores.update(_grounding(pred, windows, scores["pck"], scores["bc"]))
    return scores


def _grounding(pred: np.ndarray, windows: Windows, pck: float, bc: float) -> dict[str, float]:
    """Grounding gaps of PCK and BC (NaN for a single window: no other speech to swap in)."""
    from personalize import metrics

    n = len(pred)
    if n < 2:
        return {"grounding_pck": float("nan"), "grounding_bc": float("nan")}
    swapped = pred[mismatched_order(n)]
    pck_swapped = metrics.pck(swapped, windows.poses)
    bc_swapped = metrics.beat_consistency_poses(swapped, windows.audio)
    return {
        "grounding_pck": float(metrics.grounding_gap(pck, pck_swapped)),
        "grounding_bc": float(metrics.grounding_gap(bc, bc_swapped)),
    }


def evaluate_model(
    model: GestureModel,
    stats: PoseStats,
    experience: Experience,
    speaker_row: int,
    generator=None,
    motion_library: MotionLibrary | None = None,
) -> dict[str, float]:
    """Every score (:data:`SCORE_KEYS`) of the model's poses for ``speaker_row``.

    FID uses ``stats`` (the agent's source statistics) so that scores compare across
    strategies and experiences.

    Args:
        model: the gesture model, in eval mode.
        stats: the agent's pose statistics.
        experience: held-out data of the speaker.
        speaker_row: the style row to generate with.
        generator: a generator override (a speaker's adapter); default ``model.generator``.
        motion_library: score the poses after motion matching against it
            (:func:`personalize.matching.match_motion`, each window on its own, so the
            grounding gap's swap stays exact); None: the generator's own poses.

    Returns:
        The score dict of :func:`score_windows`.
    """
    windows, pred = scored_poses(model, stats, experience, speaker_row, generator, motion_library)
    return score_windows(pred, windows, stats)


def scored_poses(
    model: GestureModel,
    stats: PoseStats,
    experience: Experience,
    speaker_row: int,
    generator=None,
    motion_library: MotionLibrary | None = None,
) -> tuple[Windows, np.ndarray]:
    """The evaluation windows of ``experience`` and the ``(N, 64, 52, 2)`` poses scored for
    them (arguments as :func:`evaluate_model`'s), for callers that keep the poses too."""
    windows = evaluation_windows(experience)
    pred = generate_for_windows(model, stats, windows, speaker_row, generator)
    if motion_library is not None:
        pred = match_motion(pred, motion_library, audio=windows.audio)
    return windows, pred


def truth_scores(experience: Experience) -> dict[str, float]:
    """The motion scores of the real poses, the reference for a model's.

    Returns:
        ``{"bc", "grounding_pck", "grounding_bc"}``: BC of the real poses against their own
        audio (what a model's ``bc`` should come close to), and the grounding gaps of the real
        poses (how much another window of the same speaker differs from this one's truth).
    """
    from personalize import metrics

    windows = evaluation_windows(experience)
    bc = float(metrics.beat_consistency_poses(windows.poses, windows.audio))
    pck = float(metrics.pck(windows.poses, windows.poses))
    return {"bc": bc, **_grounding(windows.poses, windows, pck, bc)}


def mean_pose_scores(stats: PoseStats, experience: Experience) -> dict[str, float]:
    """Scores of the constant mean-pose baseline (the source mean) on ``experience``."""
    windows = evaluation_windows(experience)
    mean_pose = stats.decode(np.zeros(stats.mean.shape, np.float32))
    pred = np.broadcast_to(mean_pose, windows.poses.shape).copy()
    return score_windows(pred, windows, stats)
