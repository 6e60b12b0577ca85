"""Pose modes: k-means on per-frame pose + velocity + speed features (SPEC 3, L_mix).

The cluster classifier is trained to predict these labels, and the mode-F1 metric compares the
modes of generated and real frames.
"""

from __future__ import annotations

import numpy as np


def mode_features(z: np.ndarray) -> np.ndarray:
    """``(N, T, D)`` z-normalized pose windows → ``(N, T, 2D + 1)`` pose, velocity, speed."""
    z = np.asarray(z, dtype=np.float32)
    vel = np.concatenate([np.zeros_like(z[:, :1]), np.diff(z, axis=1)], axis=1)
    speed = np.linalg.norm(vel, axis=-1, keepdims=True)
    return np.concatenate([z, vel, speed], axis=-1)


def fit_modes(z: np.ndarray, num_modes: int, seed: int = 0, max_frames: int = 50_000) -> np.ndarray:
    """Fit ``num_modes`` k-means centers to the frames of ``(N, T, D)`` pose windows.

    Returns:
        ``(num_modes, 2D + 1)`` float32 centers.
    """
    from sklearn.cluster import KMeans

    feats = mode_features(z).reshape(-1, 2 * z.shape[-1] + 1)
    rng = np.random.default_rng(seed)
    if len(feats) > max_frames:
        feats = feats[rng.choice(len(feats), max_frames, replace=False)]
    km = KMeans(n_clusters=num_modes, n_init=3, random_state=seed).fit(feats)
    return km.cluster_centers_.astype(np.float32)


def align_modes(centers: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Reorder the rows of ``centers`` so that row m is the centre matched to ``reference[m]``.

    A k-means table's row order is arbitrary. Matching a new speaker's table to the model's
    (one to one, least total Euclidean distance: the assignment problem, solved by scipy) gives
    sub-generator m the speaker's cluster nearest to the pose mode it already produces.

    Returns:
        ``centers`` with its rows permuted, same shape and dtype.
    """
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    if centers.shape != reference.shape:
        raise ValueError(
            f"cannot align a table of shape {centers.shape} to one of shape {reference.shape}"
        )
    ref_rows, center_rows = linear_sum_assignment(cdist(reference, centers))
    return centers[center_rows[np.argsort(ref_rows)]]


def assign_modes(z: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Nearest-center mode label of every frame of ``(N, T, D)`` windows → ``(N, T)`` int64."""
    from personalize.metrics import assign_modes as nearest_center

    return nearest_center(mode_features(z), centers)
