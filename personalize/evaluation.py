"""Scoring a model on held-out data of one speaker (SPEC 6): the agent and benchmark use it."""

from __future__ import annotations

import numpy as np

from personalize.data.experience import WINDOW, Experience
from personalize.data.poses import PoseStats
from personalize.inference import generate_for_windows
from personalize.model import GestureModel


def evaluation_windows(experience: Experience):
    """Non-overlapping 64-frame windows: every held-out frame is scored once."""
    return experience.windows(length=WINDOW, hop=WINDOW)


def evaluate_model(
    model: GestureModel,
    stats: PoseStats,
    experience: Experience,
    speaker_row: int,
    generator=None,
) -> dict[str, float]:
    """PCK, L1, FID, W1 speed/acceleration of the model's poses for ``speaker_row``.

    FID uses ``stats`` (the agent's source statistics) so that scores compare across
    strategies and experiences.
    """
    from personalize import metrics

    windows = evaluation_windows(experience)
    pred = generate_for_windows(model, stats, windows, speaker_row, generator)
    return metrics.evaluate_poses(pred, windows.poses, stats=stats)


def mean_pose_scores(stats: PoseStats, experience: Experience) -> dict[str, float]:
    """Scores of the constant mean-pose baseline (the source mean) on ``experience``."""
    from personalize import metrics

    windows = evaluation_windows(experience)
    mean_pose = stats.decode(np.zeros(stats.mean.shape, np.float32))
    pred = np.broadcast_to(mean_pose, windows.poses.shape).copy()
    return metrics.evaluate_poses(pred, windows.poses, stats=stats)
