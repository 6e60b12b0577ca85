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
- :func:`kinematic_beats`, :func:`audio_onsets`, :func:`beat_consistency`,
  :func:`beat_consistency_poses` — beat consistency (BC, as BEAT and EMAGE): how close each
  audio onset is to a motion beat (a minimum of upper-body speed), in ``[0, 1]``, higher is
  better, with σ = 0.3 s.
- :func:`diversity_ratio` — spread of the generated elbow and wrist positions over the real
  spread (1 is the real spread; a model that holds one pose scores 0).
- :func:`grounding_gap` — a score with the true speech minus the same score with another clip's
  speech of the same speaker (0 for a model that ignores speech).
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

from personalize.data.audio import HOP_LENGTH, N_FFT, N_MELS, SAMPLE_RATE
from personalize.data.poses import (
    FPS,
    MASKED_JOINTS,
    MODEL_JOINTS,
    PoseStats,
    as_joints,
    check_finite,
    neck_relative,
)
from personalize.errors import AudioError, PoseError

__all__ = [
    "BC_SIGMA",
    "UPPER_BODY_JOINTS",
    "acceleration",
    "assign_modes",
    "audio_onsets",
    "average_final",
    "average_forgetting",
    "beat_consistency",
    "beat_consistency_poses",
    "diversity_ratio",
    "evaluate_poses",
    "fid",
    "forgetting_curve",
    "frechet_distance",
    "grounding_gap",
    "kinematic_beats",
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


# ----------------------------------------------------------------------------- beats


UPPER_BODY_JOINTS: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
"""Shoulders, elbows and wrists (RShoulder, RElbow, RWrist, LShoulder, LElbow, LWrist): the
joints whose speed gives the motion beats of :func:`kinematic_beats`."""

BEAT_ORDER = 2
"""Half-width, in pose frames, of the neighbourhood a speed minimum must be the strict minimum
of to count as a motion beat: ±2 frames (±0.13 s at 15 fps), BEAT's ``order`` at 15 fps."""

BC_SIGMA = 0.3
"""Default width of the beat consistency Gaussian, in seconds (BEAT and EMAGE both use 0.3)."""

ONSET_TOP_DB = 80.0
"""Dynamic range kept by :func:`audio_onsets`: quieter mel bins are raised to this many dB
below the clip's loudest bin, as :func:`librosa.power_to_db` does with ``top_db=80``."""


def _joint_indices(joints: Any, what: str = "joints") -> np.ndarray:
    """Validated, non-empty indices of unmasked joints."""
    idx = np.asarray(joints).reshape(-1)
    if idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"{what} must be a non-empty list of joint indices, got {joints!r}")
    bad = [int(j) for j in idx if not 0 <= j < 52 or int(j) in MASKED_JOINTS]
    if bad:
        raise ValueError(
            f"{what} holds {bad}: not a joint index in 0..51, or a masked joint "
            f"{MASKED_JOINTS} (neck, nose, eyes) that metrics never average over"
        )
    return idx


def _positive(value: Any, what: str) -> float:
    """A finite, positive float, or ``ValueError``."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a positive number, got {value!r}") from None
    if not np.isfinite(out) or out <= 0:
        raise ValueError(f"{what} must be a positive number, got {value!r}")
    return out


def _strict_minima(values: np.ndarray, order: int) -> np.ndarray:
    """Indices ``t`` (not the first or last) where ``values[t]`` is below every other value
    within ``±order`` samples."""
    n = values.shape[0]
    if n < 3:
        return np.zeros(0, dtype=np.int64)
    padded = np.pad(values, order, constant_values=np.inf)
    is_min = np.ones(n, dtype=bool)
    for k in range(1, order + 1):
        is_min &= values < padded[order - k : order - k + n]
        is_min &= values < padded[order + k : order + k + n]
    is_min[[0, -1]] = False
    return np.flatnonzero(is_min)


def kinematic_beats(poses: Any, fps: float = FPS, joints: Any = UPPER_BODY_JOINTS) -> np.ndarray:
    """Times of the motion beats of one sequence: the local minima of its upper-body speed.

    Following BEAT (Liu et al., 2022) and EMAGE (Liu et al., 2024), a gesture beat is a moment
    where the arms slow down, a local minimum of joint speed. The speed of frame ``t`` is::

        v_t = mean over the chosen joints j of ||x_{t+1,j} - x_{t-1,j}||_2 · fps / 2

    (central differences, one-sided at the first and last frame, as BEAT and EMAGE take them),
    and frame ``t`` is a beat when ``v_t`` is strictly below every other ``v`` within
    :data:`BEAT_ORDER` = 2 frames on each side (the ``order=2`` of BEAT's evaluation at 15 fps;
    EMAGE's ``order=7`` at 30 fps is ±0.23 s, about ±3.5 frames here). The first and last frame
    are never beats. A motionless stretch (equal speeds) has no beat.

    Differences from the references, on purpose: BEAT finds the minima of each joint
    separately and scores one (the right wrist); EMAGE scores 13 upper-body joints separately
    and averages their scores. Here one curve, the mean speed of ``joints``, gives one set of
    beats. EMAGE also drops minima where the speed is below 0.3 times the mean speed of that
    joint over its *training set*; BEAT applies no threshold. A pure function of one sequence
    has no training-set speed, and a threshold relative to the sequence's own mean would not
    mean the same thing, so no threshold is applied (as in BEAT). The consequence: jitter
    makes beats, so compare a model's :func:`beat_consistency` with that of the real motion
    and look at its grounding gap (:func:`grounding_gap`).

    Args:
        poses: ``(T, 52, 2)`` poses of one sequence (or the flat ``(T, 104)`` layout), pose
            units, ``T ≥ 2``. For ``(N, T, 52, 2)`` windows call it per window, or use
            :func:`beat_consistency_poses`.
        fps: frame rate of the poses; default 15 (SPEC 2.1).
        joints: the joints whose mean speed is taken; default :data:`UPPER_BODY_JOINTS`
            (1..6: shoulders, elbows, wrists). Masked joints (0, 7, 8, 9) are refused.

    Returns:
        ``(B,)`` float64 beat times in seconds, increasing; frame ``t`` is at ``t / fps``.

    Raises:
        PoseError: (a ``ValueError``) on a bad shape, NaNs, or fewer than 2 frames.
        ValueError: on a non-positive ``fps`` or bad ``joints``.
    """
    rate = _positive(fps, "fps")
    idx = _joint_indices(joints)
    x = _motion(poses, "poses", order=1)
    if x.ndim != 3:
        raise PoseError(
            f"poses have shape {x.shape}; kinematic_beats takes one sequence (T, 52, 2). "
            "For (N, T, 52, 2) windows call it per window or use beat_consistency_poses"
        )
    velocity = np.gradient(x[:, idx, :], axis=0)  # pose units per frame
    speed_curve = np.linalg.norm(velocity, axis=-1).mean(axis=-1)
    return _strict_minima(speed_curve, BEAT_ORDER).astype(np.float64) / rate


def _features(features: Any, what: str = "audio features") -> np.ndarray:
    """Validated float64 ``(..., T_a, 64)`` log-mel features."""
    arr = _numpy(features)
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise AudioError(f"{what} have dtype {arr.dtype}; expected real numbers")
    if arr.ndim < 2 or arr.shape[-1] != N_MELS:
        raise AudioError(
            f"{what} have shape {arr.shape}; expected (T_a, {N_MELS}) log_mel_400 frames "
            "from personalize.data.audio_features"
        )
    if arr.shape[-2] == 0:
        raise AudioError(f"{what} are empty (shape {arr.shape}); need at least one frame")
    if not np.all(np.isfinite(arr)):
        raise AudioError(f"{what} contain {int((~np.isfinite(arr)).sum())} NaN/inf values")
    return arr.astype(np.float64)


def audio_onsets(features: Any, audio_fps: float = 100.0) -> np.ndarray:
    """Times of the audio onsets (the audio beats) of one clip, by librosa, from its features.

    The features are ``log(mel + 1e-6)`` of a *magnitude* mel spectrogram
    (:func:`personalize.data.audio_features`). :func:`librosa.onset.onset_strength` expects a
    log-power spectrogram in dB; ``20·log10(mel) = (20 / ln 10)·log(mel)``, so the features are
    one up to a constant factor and an offset of at most ``1e-6``. They are converted to dB
    and, as :func:`librosa.power_to_db` does, every bin more than :data:`ONSET_TOP_DB` = 80 dB
    below the clip's loudest bin is raised to that floor. Without the floor the ``1e-6``
    (-120 dB) floor of silent stretches lets inaudible changes count as onsets: a tone burst
    in digital silence gives a second, spurious onset. Then::

        env = librosa.onset.onset_strength(S=dB.T, center=False)  # mean positive flux
        t = librosa.onset.onset_detect(onset_envelope=env, units="time",
                                       sr=16000, hop_length=160)

    (``sr = 160 · audio_fps``, ``hop_length = 160``: they set the peak-picking windows,
    30 ms and 100 ms). No backtracking, as EMAGE (BEAT backtracks to the preceding RMS
    minimum). With ``center=False``, envelope frame ``j`` is the rise into feature frame ``j``,
    whose STFT frame spans samples ``[160 j, 160 j + 512)`` with the 400-sample window centred
    in it (librosa pads the window to n_fft, centred), so its centre is at
    ``j / audio_fps + 0.016`` s (n_fft / 2 at 16 kHz, not win_length / 2 = 0.0125 s); that
    offset is added. On tone or noise bursts the onsets come out 4 to 11 ms before the true onset:
    the first frame whose window touches the burst has the largest log-flux.

    Args:
        features: ``(T_a, 64)`` ``log_mel_400`` features of one clip at ``audio_fps``.
        audio_fps: feature frames per second; default 100.

    Returns:
        ``(A,)`` float64 onset times in seconds, increasing; empty for a silent or constant
        clip, or one shorter than 2 frames.

    Raises:
        AudioError: (a ``ValueError``) on a bad shape, NaNs or empty features.
        ValueError: on a non-positive ``audio_fps``.
    """
    import librosa

    rate = _positive(audio_fps, "audio_fps")
    feats = _features(features)
    if feats.ndim != 2:
        raise AudioError(
            f"audio features have shape {feats.shape}; audio_onsets takes one clip (T_a, 64). "
            "For (N, T_a, 64) windows call it per window or use beat_consistency_poses"
        )
    if feats.shape[0] < 2:
        return np.zeros(0, dtype=np.float64)
    db = feats.T * (20.0 / np.log(10.0))  # (64, T_a): dB of the magnitude mel spectrogram
    db = np.maximum(db, db.max() - ONSET_TOP_DB)
    env = librosa.onset.onset_strength(S=db, center=False)
    times = librosa.onset.onset_detect(
        onset_envelope=env, sr=rate * HOP_LENGTH, hop_length=HOP_LENGTH, units="time"
    )
    return np.asarray(times, dtype=np.float64) + N_FFT / 2 / SAMPLE_RATE


def _beat_times(times: Any, what: str) -> np.ndarray:
    """Validated 1-D finite float64 beat times."""
    arr = _numpy(times)
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{what} have dtype {arr.dtype}; expected times in seconds")
    arr = arr.astype(np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{what} have shape {arr.shape}; expected a 1-D array of times (s)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} contain NaN or infinite times")
    return arr


def _bc_terms(motion: np.ndarray, audio: np.ndarray, sigma: float) -> np.ndarray:
    """Per-audio-beat terms ``exp(-min_m (t_a - t_m)² / 2σ²)`` (0 without motion beats)."""
    if motion.size == 0:
        return np.zeros(audio.shape[0])
    gap = np.abs(audio[:, None] - motion[None, :]).min(axis=1)
    return np.exp(-(gap**2) / (2.0 * sigma**2))


def beat_consistency(motion_beats: Any, audio_beats: Any, sigma: float = BC_SIGMA) -> float:
    """Beat consistency (BC) of motion beats with audio beats, as BEAT and EMAGE compute it.

    ::

        BC = (1 / |A|) · Σ_{a ∈ A} exp(-min_{m ∈ M} (t_a - t_m)² / (2 σ²))

    with ``A`` the audio beats and ``M`` the motion beats. The mean runs over the **audio**
    beats: every audio onset looks for its nearest motion beat. That is the direction of the
    reference code of BEAT (``alignment.GAHR(pose_beats, audio_beats, sigma)`` averages over
    its second argument, the audio beats) and of EMAGE, which reuses it; AIST++'s Beat Align
    Score averages the other way, over the motion beats. ``sigma = 0.3`` s is the value BEAT
    (``alignment(0.3, 2)``, 15 fps) and EMAGE (``alignment(0.3, 7, ...)``, 30 fps) evaluate
    with; times are in seconds in both, so no frame-rate conversion is needed, and our 15 fps
    rounds a motion beat by at most 1/30 s, small against σ.

    An audio beat whose nearest motion beat is 1 σ away adds ``exp(-0.5) ≈ 0.61``. As the mean
    runs over audio beats, extra motion beats never lower BC: dense jitter scores near 1 and a
    motionless model scores 0. Read BC next to the BC of the real motion on the same audio.

    Args:
        motion_beats: ``(M,)`` motion beat times in seconds (:func:`kinematic_beats`).
        audio_beats: ``(A,)`` audio beat times in seconds (:func:`audio_onsets`).
        sigma: width of the Gaussian in seconds; default :data:`BC_SIGMA` = 0.3.

    Returns:
        BC in ``[0, 1]``; higher is better. ``0.0`` when there are audio beats but no motion
        beat; NaN when there is no audio beat (nothing to be consistent with).

    Raises:
        ValueError: on arrays that are not 1-D finite times, or a non-positive ``sigma``.
    """
    width = _positive(sigma, "sigma")
    motion = _beat_times(motion_beats, "motion beats")
    audio = _beat_times(audio_beats, "audio beats")
    if audio.size == 0:
        return float("nan")
    return float(_bc_terms(motion, audio, width).mean())


def beat_consistency_poses(
    poses: Any,
    features: Any,
    fps: float = FPS,
    audio_fps: float = 100.0,
    sigma: float = BC_SIGMA,
) -> float:
    """Beat consistency of poses with their own audio features (one clip or many windows).

    Motion beats come from :func:`kinematic_beats` (upper-body joints), audio beats from
    :func:`audio_onsets`, and :func:`beat_consistency` compares them. With ``N`` windows the
    beats of each window are matched within that window only, and the terms of all windows
    are pooled::

        BC = Σ_windows Σ_{a ∈ A_w} exp(-min_{m ∈ M_w} (t_a - t_m)² / (2 σ²)) / Σ_windows |A_w|

    so every audio beat weighs the same, whichever window it falls in. The poses and features
    of a window must start at the same instant (pose frame 0 and audio frame 0 at ``t = 0``).

    Args:
        poses: ``(T, 52, 2)`` or ``(N, T, 52, 2)`` poses at ``fps``, pose units, ``T ≥ 2``.
        features: ``(T_a, 64)`` or ``(N, T_a, 64)`` ``log_mel_400`` features at
            ``audio_fps``, the same number of windows as ``poses``.
        fps: pose frame rate; default 15.
        audio_fps: feature frame rate; default 100.
        sigma: width of the Gaussian in seconds; default :data:`BC_SIGMA` = 0.3.

    Returns:
        The pooled BC in ``[0, 1]``; higher is better. NaN when no window has an audio beat.

    Raises:
        PoseError: (a ``ValueError``) on bad poses.
        AudioError: (a ``ValueError``) on bad features or a window count that does not match.
        ValueError: on a non-positive ``fps``, ``audio_fps`` or ``sigma``.
    """
    width = _positive(sigma, "sigma")
    x = _motion(poses, "poses", order=1)
    feats = _features(features)
    if feats.ndim != x.ndim - 1 or feats.shape[:-2] != x.shape[:-3]:
        raise AudioError(
            f"audio features have shape {feats.shape} but poses have shape {x.shape}; pass "
            "(T_a, 64) with (T, 52, 2), or (N, T_a, 64) with (N, T, 52, 2) for the same N"
        )
    if x.ndim == 3:
        x, feats = x[None], feats[None]
    total, count = 0.0, 0
    for window, feat in zip(x, feats, strict=True):
        audio = audio_onsets(feat, audio_fps)
        motion = kinematic_beats(window, fps)
        total += float(_bc_terms(motion, audio, width).sum())
        count += audio.size
    return total / count if count else float("nan")


# ----------------------------------------------------------------------------- diversity


def diversity_ratio(pred: Any, true: Any, joints: Any = (2, 3, 5, 6)) -> float:
    """Spread of the generated arm positions over the spread of the real ones.

    With ``p`` and ``t`` the neck-relative joints, all frames of all windows pooled::

        D = mean over j ∈ joints, c ∈ {x, y} of std_frames(p_jc)
            / mean over j ∈ joints, c ∈ {x, y} of std_frames(t_jc)

    (population standard deviations). ``1.0`` means the generated elbows and wrists cover as
    much space as the real ones; a model that holds one pose scores 0, and regression to the
    mean pose pulls it below 1. Scaling every generated coordinate by ``s`` scores ``s``.

    Args:
        pred: ``(..., 52, 2)`` generated poses, pose units.
        true: ``(..., 52, 2)`` real poses; the number of frames may differ from ``pred``.
        joints: the joints compared; default ``(2, 3, 5, 6)``, the elbows and wrists.
            Masked joints (0, 7, 8, 9) are refused.

    Returns:
        The dimensionless ratio, ``≥ 0``; closer to 1 is better.

    Raises:
        PoseError: (a ``ValueError``) on bad shapes, NaNs, empty input, or true poses whose
            chosen joints do not move (mean standard deviation below ``1e-6`` pose units):
            the ratio is undefined.
        ValueError: on bad ``joints``.
    """
    idx = _joint_indices(joints)
    p = _poses(pred, "predicted poses").reshape(-1, 52, 2)[:, idx, :]
    t = _poses(true, "true poses").reshape(-1, 52, 2)[:, idx, :]
    spread_true = float(t.std(axis=0).mean())
    if spread_true < 1e-6:
        raise PoseError(
            f"true poses have no spread at joints {idx.tolist()} (mean standard deviation "
            f"{spread_true:.3g} pose units over {t.shape[0]} frame(s)); the diversity ratio "
            "needs real motion: pass more frames or other joints"
        )
    return float(p.std(axis=0).mean()) / spread_true


def grounding_gap(matched: float, mismatched: float) -> float:
    """Grounding gap: a score with the true speech minus the same score with other speech.

    ``gap = matched - mismatched``, where ``matched`` is a metric (PCK, or
    :func:`beat_consistency_poses`) of the poses generated from a window's own audio, and
    ``mismatched`` the same metric, against the same truth, of the poses generated from the
    audio of another clip of the same speaker. A model that ignores speech generates the same
    poses either way and scores 0; a positive gap means the speech moved the gestures towards
    the truth. Use it for higher-is-better metrics; the units are the metric's.

    Args:
        matched: the metric with the true audio.
        mismatched: the metric with mismatched audio of the same speaker.

    Returns:
        ``matched - mismatched``; higher is better. NaN if either is NaN (e.g. a BC with no
        audio beat).

    Raises:
        ValueError: if either value is not a real number, or is infinite.
    """
    values = []
    for name, value in (("matched", matched), ("mismatched", mismatched)):
        arr = _numpy(value)
        if arr.size != 1 or not np.issubdtype(arr.dtype, np.number) or arr.dtype == bool:
            raise ValueError(f"{name} must be one real number (a metric value), got {value!r}")
        if np.iscomplexobj(arr) or np.isinf(arr).any():
            raise ValueError(f"{name} must be a finite real number or NaN, got {value!r}")
        values.append(float(arr.reshape(-1)[0]))
    return values[0] - values[1]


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
