"""Scores of generated gestures against the truth, and of a continual run (SPEC 6).

Every pose metric is a pure function on arrays of poses of shape ``(..., 52, 2)`` (the flat PATS
``(..., 104)`` layout and torch tensors are accepted too). Poses are in the units of SPEC 2.1:
PATS-normalized, so that the RShoulder-Neck segment is 167 pose units long. Metrics are taken in
the neck-relative frame (:func:`personalize.data.poses.neck_relative`): the absolute neck
position that PATS keeps in joint 0 never changes a score. The neck, nose and eyes (joints
0, 7, 8, 9, :data:`~personalize.data.poses.MASKED_JOINTS`) are never averaged over.

What each metric measures:

- :func:`pck` — fraction of joints within a threshold of the truth, relative to the size of the
  true skeleton in that frame (higher is better, in ``[0, 1]``).
- :func:`l1` — mean absolute coordinate error, in pose units (lower is better).
- :func:`fid` — Fréchet distance between Gaussians fitted to generated and real per-frame
  z-normalized 96-d pose vectors (lower is better). Like the FID of images it assumes both
  distributions are well described by their first two moments, ignores time, and is biased
  upwards for few frames: compare numbers computed on the same number of frames only.
- :func:`w1_speed`, :func:`w1_acceleration` — Wasserstein-1 distance between the distributions of
  per-frame mean joint speed (pose units/s) and acceleration (pose units/s²), at 15 fps.
- :func:`mode_f1` — support-weighted F1 of the gesture *modes* (nearest k-means centers,
  :func:`assign_modes`) of generated frames against those of the aligned real frames.
- :func:`average_final`, :func:`average_forgetting`, :func:`forgetting_curve` — continual scores
  from a matrix ``R`` where ``R[i, j]`` is a metric of the model after experience ``i`` on the
  test data of speaker ``j``; speaker ``j`` is learned at experience ``j`` (0-based).

:func:`evaluate_poses` is the one place the agent and the benchmark get their scores from.
See ``docs/metrics.md`` for the exact definitions.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from personalize.data.poses import (
    FPS,
    MODEL_JOINTS,
    PoseStats,
    as_joints,
    check_finite,
    neck_relative,
)
from personalize.errors import PoseError

__all__ = [
    "acceleration",
    "assign_modes",
    "average_final",
    "average_forgetting",
    "evaluate_poses",
    "fid",
    "forgetting_curve",
    "frechet_distance",
    "l1",
    "mode_f1",
    "pck",
    "speed",
    "w1_acceleration",
    "w1_speed",
]

_MODEL = np.asarray(MODEL_JOINTS)


# ----------------------------------------------------------------------------- input checks


def _numpy(x: Any) -> np.ndarray:
    """Array view of ``x``; torch tensors are detached and moved to the CPU first."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _poses(x: Any, what: str) -> np.ndarray:
    """Validated neck-relative float64 ``(..., 52, 2)`` poses."""
    arr = _numpy(x)
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise PoseError(f"{what} have dtype {arr.dtype}; expected real numbers")
    try:
        joints = as_joints(arr)
    except PoseError as err:
        raise PoseError(f"{what}: {err}") from None
    if joints.size == 0:
        raise PoseError(f"{what} are empty (shape {joints.shape}); need at least one frame")
    check_finite(joints.reshape(-1, *joints.shape[-2:]), what)
    return neck_relative(joints).astype(np.float64)


def _pair(pred: Any, true: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validated prediction and truth of the same shape."""
    p = _poses(pred, "predicted poses")
    t = _poses(true, "true poses")
    if p.shape != t.shape:
        raise PoseError(
            f"predicted poses have shape {p.shape} but true poses have shape {t.shape}; "
            "pass frame-aligned arrays of the same shape"
        )
    return p, t


def _motion(poses: Any, what: str, order: int) -> np.ndarray:
    """Validated poses with a time axis (``(T, 52, 2)`` or ``(N, T, 52, 2)``) of enough frames."""
    joints = _poses(poses, what)
    if joints.ndim not in (3, 4):
        raise PoseError(
            f"{what} have shape {joints.shape}; expected (T, 52, 2) or (N, T, 52, 2) "
            "with time on the third axis from the end"
        )
    if joints.shape[-3] < order + 1:
        raise PoseError(
            f"{what} have {joints.shape[-3]} frames along time; need at least {order + 1} "
            f"to take a {'first' if order == 1 else 'second'} difference"
        )
    return joints


# ----------------------------------------------------------------------------- accuracy


def pck(pred: Any, true: Any, alphas: Sequence[float] = (0.1, 0.2)) -> float:
    """Percentage of correct keypoints, averaged over thresholds (SPEC 6).

    With ``p`` and ``t`` the neck-relative predicted and true joints of a frame, and the size of
    the true skeleton ``s = max(max_k t_kx - min_k t_kx, max_k t_ky - min_k t_ky)`` taken over
    all 52 joints (the neck, at the origin, included), joint ``j`` is correct at threshold ``α``
    when ``||p_j - t_j||_2 < α·s``. Then::

        PCK = mean over α, frames and the 48 non-masked joints of [joint correct]

    Args:
        pred: ``(..., 52, 2)`` generated poses, pose units.
        true: true poses of the same shape.
        alphas: thresholds, as fractions of the skeleton size; default ``(0.1, 0.2)``.

    Returns:
        PCK in ``[0, 1]``; higher is better.

    Raises:
        PoseError: (a ``ValueError``) on a bad or mismatched shape, NaNs or empty input.
        ValueError: if ``alphas`` is empty or holds a negative value.
    """
    p, t = _pair(pred, true)
    alpha = np.asarray(alphas, dtype=np.float64).reshape(-1)
    if alpha.size == 0 or not np.all(np.isfinite(alpha)) or np.any(alpha < 0):
        raise ValueError(f"alphas must be a non-empty list of non-negative numbers, got {alphas}")
    size = (t.max(axis=-2) - t.min(axis=-2)).max(axis=-1)  # (...,)
    dist = np.linalg.norm(p[..., _MODEL, :] - t[..., _MODEL, :], axis=-1)  # (..., 48)
    correct = dist[None] < alpha.reshape(-1, *([1] * dist.ndim)) * size[None, ..., None]
    return float(correct.mean())


def l1(pred: Any, true: Any) -> float:
    """Mean absolute error of joint coordinates (SPEC 6).

    ``L1 = mean over frames, the 48 non-masked joints and both axes of |p - t|``, with ``p`` and
    ``t`` neck-relative. A shift of every joint by ``(d, 0)`` gives ``d/2``; by ``(d, d)``, ``d``.

    Args:
        pred: ``(..., 52, 2)`` generated poses, pose units.
        true: true poses of the same shape.

    Returns:
        The error in pose units (the shoulder is 167); lower is better.

    Raises:
        PoseError: (a ``ValueError``) on a bad or mismatched shape, NaNs or empty input.
    """
    p, t = _pair(pred, true)
    return float(np.abs(p[..., _MODEL, :] - t[..., _MODEL, :]).mean())


# ----------------------------------------------------------------------------- FID


def frechet_distance(mu1: Any, sigma1: Any, mu2: Any, sigma2: Any, eps: float = 1e-6) -> float:
    """Fréchet (2-Wasserstein) distance between two Gaussians, pure numpy/scipy.

    ``d² = ||μ1 - μ2||² + Tr(Σ1 + Σ2 - 2·(Σ1·Σ2)^{1/2})``, with the matrix square root from
    :func:`scipy.linalg.sqrtm`. When ``Σ1·Σ2`` is singular and its square root comes out
    non-finite, ``eps`` is added to the diagonal of both covariances and the root is taken again
    (the fallback of the TTUR / pytorch-fid reference). A small imaginary part, from numerical
    error, is dropped; a large one raises. Round-off can make the result a tiny negative number;
    it is clipped at 0. 1-D Gaussians may be given as scalars (``sigma`` is the variance).

    Args:
        mu1: ``(F,)`` mean of the first Gaussian.
        sigma1: ``(F, F)`` covariance of the first Gaussian.
        mu2: ``(F,)`` mean of the second Gaussian.
        sigma2: ``(F, F)`` covariance of the second Gaussian.
        eps: diagonal offset of the singular-product fallback; default ``1e-6``.

    Returns:
        The squared Fréchet distance, in squared units of the features.

    Raises:
        ValueError: on mismatched shapes, non-finite input, or when the square root keeps an
            imaginary diagonal component above ``1e-3`` (its size is in the message).
    """
    from scipy import linalg

    m1 = np.atleast_1d(_numpy(mu1).astype(np.float64))
    m2 = np.atleast_1d(_numpy(mu2).astype(np.float64))
    s1 = np.atleast_2d(_numpy(sigma1).astype(np.float64))
    s2 = np.atleast_2d(_numpy(sigma2).astype(np.float64))
    if m1.ndim != 1 or m1.shape != m2.shape or m1.size == 0:
        raise ValueError(
            f"means must be non-empty vectors of the same length, got {m1.shape} and {m2.shape}"
        )
    dim = m1.shape[0]
    if s1.shape != (dim, dim) or s2.shape != (dim, dim):
        raise ValueError(
            f"covariances must be ({dim}, {dim}) to match the means, got {s1.shape} and {s2.shape}"
        )
    for name, arr in (("mu1", m1), ("sigma1", s1), ("mu2", m2), ("sigma2", s2)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or infinite values")

    def _sqrt_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():  # scipy warns on singular input; we check the result
            warnings.simplefilter("ignore")
            return np.asarray(linalg.sqrtm(a @ b))

    covmean = _sqrt_product(s1, s2)
    if not np.all(np.isfinite(covmean)):
        offset = np.eye(dim) * eps
        covmean = _sqrt_product(s1 + offset, s2 + offset)
        if not np.all(np.isfinite(covmean)):
            raise ValueError(
                f"the covariance product has no finite square root even with eps={eps} "
                "on the diagonal; use more samples or a larger eps"
            )
    if np.iscomplexobj(covmean):
        imag = float(np.max(np.abs(np.diagonal(covmean).imag)))
        if imag > 1e-3:
            raise ValueError(
                f"the square root of the covariance product has an imaginary component of "
                f"{imag:.3g}; the covariances are not positive semi-definite or badly "
                "conditioned"
            )
        covmean = covmean.real
    diff = m1 - m2
    value = diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(covmean)
    return float(max(value, 0.0))


def _gaussian(features: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean and (unbiased) covariance of ``(N, F)`` features."""
    if features.shape[0] < 2:
        raise PoseError(f"{what} have {features.shape[0]} frame(s); FID needs at least 2")
    return features.mean(axis=0), np.cov(features, rowvar=False)


def fid(pred: Any, true: Any, stats: PoseStats | None = None) -> float:
    """Fréchet distance between generated and real pose distributions (SPEC 6).

    Every frame is encoded to its z-normalized 96-d model vector with ``stats``
    (:meth:`PoseStats.encode`); all frames are pooled, a Gaussian is fitted to each set (mean
    and unbiased covariance) and :func:`frechet_distance` compares them. ``pred`` and ``true``
    may hold different numbers of frames.

    Args:
        pred: ``(..., 52, 2)`` generated poses, pose units (at least 2 frames).
        true: ``(..., 52, 2)`` real poses (at least 2 frames).
        stats: the normalization statistics; benchmarks pass the agent's source statistics so
            that every strategy and experience is measured in the same units. ``None`` (the
            default) fits them to ``true`` (:meth:`PoseStats.fit`).

    Returns:
        FID in squared z-units (dimensionless); lower is better.

    Raises:
        PoseError: (a ``ValueError``) on a bad shape, NaNs, or fewer than 2 frames.
    """
    p = _poses(pred, "predicted poses").reshape(-1, 52, 2)
    t = _poses(true, "true poses").reshape(-1, 52, 2)
    if stats is None:
        stats = PoseStats.fit(t)
    fp = stats.encode(p).astype(np.float64)
    ft = stats.encode(t).astype(np.float64)
    mu1, s1 = _gaussian(fp, "predicted poses")
    mu2, s2 = _gaussian(ft, "true poses")
    return frechet_distance(mu1, s1, mu2, s2)


# ----------------------------------------------------------------------------- motion


def speed(poses: Any, fps: float = FPS) -> np.ndarray:
    """Per-frame mean joint speed.

    ``v_t = fps · mean over the 48 non-masked joints of ||x_{t+1,j} - x_{t,j}||_2`` for
    ``t = 0 .. T-2``, differences taken along time within each window.

    Args:
        poses: ``(T, 52, 2)`` clip or ``(N, T, 52, 2)`` windows, pose units, ``T ≥ 2``.
        fps: frame rate of the poses; default 15 (SPEC 2.1).

    Returns:
        ``(T-1,)`` or ``(N, T-1)`` speeds in pose units per second.

    Raises:
        PoseError: (a ``ValueError``) on a bad shape, NaNs, or fewer than 2 frames.
    """
    x = _motion(poses, "poses", order=1)[..., _MODEL, :]
    step = np.linalg.norm(np.diff(x, n=1, axis=-3), axis=-1)
    return step.mean(axis=-1) * float(fps)


def acceleration(poses: Any, fps: float = FPS) -> np.ndarray:
    """Per-frame mean joint acceleration magnitude.

    ``a_t = fps² · mean over the 48 non-masked joints of ||x_{t+2,j} - 2x_{t+1,j} + x_{t,j}||_2``
    for ``t = 0 .. T-3``, differences taken along time within each window.

    Args:
        poses: ``(T, 52, 2)`` clip or ``(N, T, 52, 2)`` windows, pose units, ``T ≥ 3``.
        fps: frame rate of the poses; default 15 (SPEC 2.1).

    Returns:
        ``(T-2,)`` or ``(N, T-2)`` accelerations in pose units per second squared.

    Raises:
        PoseError: (a ``ValueError``) on a bad shape, NaNs, or fewer than 3 frames.
    """
    x = _motion(poses, "poses", order=2)[..., _MODEL, :]
    step = np.linalg.norm(np.diff(x, n=2, axis=-3), axis=-1)
    return step.mean(axis=-1) * float(fps) ** 2


def _w1(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import wasserstein_distance

    return float(wasserstein_distance(a.reshape(-1), b.reshape(-1)))


def w1_speed(pred: Any, true: Any, fps: float = FPS) -> float:
    """Wasserstein-1 distance between the distributions of :func:`speed` (SPEC 6).

    ``W1 = ∫ |F_pred(v) - F_true(v)| dv`` over the empirical CDFs of all per-frame speeds of
    each input (the inputs may hold different numbers of frames or windows).

    Args:
        pred: ``(T, 52, 2)`` or ``(N, T, 52, 2)`` generated poses, ``T ≥ 2``.
        true: real poses, same layout.
        fps: frame rate; default 15.

    Returns:
        The distance in pose units per second; lower is better.

    Raises:
        PoseError: (a ``ValueError``) on a bad shape, NaNs, or too few frames.
    """
    return _w1(speed(pred, fps), speed(true, fps))


def w1_acceleration(pred: Any, true: Any, fps: float = FPS) -> float:
    """Wasserstein-1 distance between the distributions of :func:`acceleration` (SPEC 6).

    Args:
        pred: ``(T, 52, 2)`` or ``(N, T, 52, 2)`` generated poses, ``T ≥ 3``.
        true: real poses, same layout.
        fps: frame rate; default 15.

    Returns:
        The distance in pose units per second squared; lower is better.

    Raises:
        PoseError: (a ``ValueError``) on a bad shape, NaNs, or too few frames.
    """
    return _w1(acceleration(pred, fps), acceleration(true, fps))


# ----------------------------------------------------------------------------- modes


def assign_modes(features: Any, centers: Any) -> np.ndarray:
    """Index of the nearest center (squared Euclidean distance) of each feature vector.

    Args:
        features: ``(..., F)`` features, e.g. :meth:`PoseStats.encode` vectors (``F = 96``).
        centers: ``(M, F)`` k-means centers in the same feature space.

    Returns:
        ``(...,)`` int64 mode labels in ``[0, M)``.

    Raises:
        ValueError: on mismatched feature sizes, empty input or non-finite values.
    """
    f = _numpy(features).astype(np.float64)
    c = _numpy(centers).astype(np.float64)
    if c.ndim != 2 or c.shape[0] == 0:
        raise ValueError(f"centers must be a non-empty (M, F) array, got shape {c.shape}")
    if f.ndim < 1 or f.shape[-1] != c.shape[1]:
        raise ValueError(
            f"features have shape {f.shape} but centers have {c.shape[1]} features; "
            "featurize both the same way"
        )
    if f.size == 0:
        raise ValueError("features are empty; need at least one frame")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(c))):
        raise ValueError("features or centers contain NaN or infinite values")
    flat = f.reshape(-1, c.shape[1])
    d2 = (flat**2).sum(1)[:, None] - 2.0 * flat @ c.T + (c**2).sum(1)[None, :]
    return d2.argmin(axis=1).reshape(f.shape[:-1]).astype(np.int64)


def mode_f1(pred_labels: Any, true_labels: Any) -> float:
    """Support-weighted F1 of generated modes against the modes of the aligned real frames.

    Frame ``k``'s generated mode counts as a prediction of its real mode. Per mode ``m``,
    ``F1_m = 2·P_m·R_m / (P_m + R_m)`` (0 when undefined), and
    ``Mode F1 = Σ_m n_m·F1_m / Σ_m n_m`` with ``n_m`` the number of real frames in mode ``m``
    (``sklearn.metrics.f1_score(average="weighted")``).

    Args:
        pred_labels: ``(...,)`` integer modes of the generated frames (:func:`assign_modes`).
        true_labels: integer modes of the real frames, same shape.

    Returns:
        Mode F1 in ``[0, 1]``; higher is better.

    Raises:
        ValueError: on mismatched shapes or empty input.
    """
    from sklearn.metrics import f1_score

    p, t = _numpy(pred_labels), _numpy(true_labels)
    if p.ndim == 0 or p.shape != t.shape:
        raise ValueError(
            f"mode labels must be arrays of the same shape, got {p.shape} and {t.shape}"
        )
    if t.size == 0:
        raise ValueError("mode labels are empty; need at least one frame")
    for name, arr in (("pred_labels", p), ("true_labels", t)):
        if not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"{name} have dtype {arr.dtype}; expected integer mode labels")
    return float(f1_score(t.reshape(-1), p.reshape(-1), average="weighted", zero_division=0))


# ----------------------------------------------------------------------------- continual


def _result_matrix(r: Any) -> np.ndarray:
    """Validated ``(M, M)`` results whose cells ``R[i, j]``, ``j ≤ i``, are finite."""
    arr = _numpy(r).astype(np.float64)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] == 0:
        raise ValueError(
            f"R must be a non-empty square (M, M) matrix (rows: experiences, columns: "
            f"speakers), got shape {arr.shape}"
        )
    lower = np.tril(np.ones(arr.shape, dtype=bool))
    bad = lower & ~np.isfinite(arr)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise ValueError(
            f"R[{i}][{j}] is {arr[i, j]}; every cell with j <= i (speaker j already learned "
            "after experience i) must be a finite score"
        )
    return arr


def average_final(r: Any) -> float:
    """Average final score: ``mean_j R[M-1, j]`` (SPEC 6, "Average Final Accuracy").

    Args:
        r: ``(M, M)`` results; ``R[i, j]`` = metric after experience ``i`` on speaker ``j``.
            Cells with ``j > i`` (speakers not learned yet) are ignored and may be NaN.

    Returns:
        The mean of the last row, in the metric's units.

    Raises:
        ValueError: on a non-square matrix or a non-finite cell with ``j ≤ i``.
    """
    arr = _result_matrix(r)
    return float(arr[-1].mean())


def average_forgetting(r: Any, higher_is_better: bool = True) -> float:
    """Average forgetting over the speakers learned before the last experience (SPEC 6).

    For ``j < M-1``, with the best value over experiences ``j .. M-2`` (before the last)::

        f_j = max_{j≤i≤M-2} R[i, j] - R[M-1, j]     (higher is better, e.g. PCK)
        f_j = R[M-1, j] - min_{j≤i≤M-2} R[i, j]     (lower is better, e.g. FID)

    and the result is ``mean_j f_j``. A positive number means forgotten; a negative one means
    the last experience improved old speakers (backward transfer). With ``M = 1`` there is no
    earlier speaker and the result is ``0.0``.

    Args:
        r: ``(M, M)`` results; cells with ``j > i`` are ignored and may be NaN.
        higher_is_better: ``True`` for accuracy-like metrics (PCK), ``False`` for distances
            (FID, L1, W1); default ``True``.

    Returns:
        The average forgetting, in the metric's units.

    Raises:
        ValueError: on a non-square matrix or a non-finite cell with ``j ≤ i``.
    """
    arr = _result_matrix(r)
    m = arr.shape[0]
    if m == 1:
        return 0.0
    drops = []
    for j in range(m - 1):
        history, final = arr[j : m - 1, j], arr[m - 1, j]
        drops.append(history.max() - final if higher_is_better else final - history.min())
    return float(np.mean(drops))


def forgetting_curve(r: Any, higher_is_better: bool = True) -> np.ndarray:
    """Per-speaker ``(1 - forgetting)`` in percent across experiences, for plots.

    With ``best_{i,j}`` the best value speaker ``j`` had over experiences ``j .. i``::

        C[i, j] = 100 · R[i, j] / max_{j≤k≤i} R[k, j]     (higher is better)
        C[i, j] = 100 · min_{j≤k≤i} R[k, j] / R[i, j]     (lower is better)

    so ``C[j, j] = 100`` and a speaker that keeps its best score stays at 100. ``0/0`` counts as
    100 and any other zero denominator as NaN; the ratio assumes a non-negative metric. Cells
    with ``i < j`` are NaN. Column ``j`` is the curve of speaker ``j`` over experiences.

    Args:
        r: ``(M, M)`` results; cells with ``j > i`` are ignored and may be NaN.
        higher_is_better: ``True`` for PCK-like metrics, ``False`` for FID-like ones.

    Returns:
        ``(M, M)`` float64 percentages indexed like ``R``.

    Raises:
        ValueError: on a non-square matrix or a non-finite cell with ``j ≤ i``.
    """
    arr = _result_matrix(r)
    m = arr.shape[0]
    out = np.full((m, m), np.nan)
    for j in range(m):
        col = arr[j:, j]
        best = np.maximum.accumulate(col) if higher_is_better else np.minimum.accumulate(col)
        num, den = (col, best) if higher_is_better else (best, col)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = 100.0 * num / den
        ratio[(den == 0) & (num == 0)] = 100.0
        ratio[(den == 0) & (num != 0)] = np.nan
        out[j:, j] = ratio
    return out


# ----------------------------------------------------------------------------- all at once


def evaluate_poses(pred: Any, true: Any, stats: PoseStats | None = None) -> dict[str, float]:
    """All pose scores of generated against aligned real motion (SPEC 6).

    Args:
        pred: ``(T, 52, 2)`` or ``(N, T, 52, 2)`` generated poses at 15 fps, pose units,
            ``T ≥ 3``.
        true: real poses of the same shape, frame-aligned with ``pred``.
        stats: normalization statistics for :func:`fid`; ``None`` fits them to ``true``.

    Returns:
        ``{"pck", "l1", "fid", "w1_speed", "w1_accel"}`` as floats (see each function).

    Raises:
        PoseError: (a ``ValueError``) on bad or mismatched shapes, NaNs, or too few frames.
    """
    p, t = _pair(pred, true)
    _motion(p, "predicted poses", order=2)
    return {
        "pck": pck(p, t),
        "l1": l1(p, t),
        "fid": fid(p, t, stats=stats),
        "w1_speed": w1_speed(p, t),
        "w1_accel": w1_acceleration(p, t),
    }
