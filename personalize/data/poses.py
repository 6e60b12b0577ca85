"""The 52-joint PATS pose layout and the conversions the SDK uses (SPEC 2.1).

Poses are 2D keypoints at 15 fps. On disk PATS stores a flat ``(T, 104)`` vector laid out as
``reshape(T, 2, 52)`` (52 x values, then 52 y values); in memory the SDK uses ``(T, 52, 2)``.
The model sees a 96-d vector: the 48 joints left after masking the neck, nose and eyes,
z-normalized with statistics of the source speaker's training data (:class:`PoseStats`).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from personalize.errors import DataError, PoseError

FPS = 15
"""Pose frame rate of the PATS layout, frames per second."""

NUM_JOINTS = 52
SHOULDER_WIDTH = 167.0
"""Length of the RShoulder-Neck segment after PATS normalization, in pose units."""

_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Little")
_HAND = [f"{finger}{k}" for finger in _FINGERS for k in range(1, 5)]

JOINT_NAMES: tuple[str, ...] = (
    "Neck",
    "RShoulder", "RElbow", "RWrist",
    "LShoulder", "LElbow", "LWrist",
    "Nose", "REye", "LEye",
    "LHandRoot", *[f"L{name}" for name in _HAND],
    "RHandRoot", *[f"R{name}" for name in _HAND],
)  # fmt: skip
"""Joint names in PATS order."""

PARENTS: tuple[int, ...] = (
    -1, 0, 1, 2, 0, 4, 5, 0, 7, 7, 6, 10, 11, 12, 13, 10, 15, 16, 17, 10, 19, 20, 21, 10, 23,
    24, 25, 10, 27, 28, 29, 3, 31, 32, 33, 34, 31, 36, 37, 38, 31, 40, 41, 42, 31, 44, 45, 46,
    31, 48, 49, 50,
)  # fmt: skip
"""Parent of each joint (-1 for the root, the neck)."""

MASKED_JOINTS: tuple[int, ...] = (0, 7, 8, 9)
"""Joints the model does not predict and metrics do not average over (neck, nose, eyes)."""

MODEL_JOINTS: tuple[int, ...] = tuple(j for j in range(NUM_JOINTS) if j not in MASKED_JOINTS)
"""The 48 joints of the model vector, in PATS order."""

MODEL_DIM = 2 * len(MODEL_JOINTS)
"""Size of the model's pose vector (96)."""

RSHOULDER, LSHOULDER, RWRIST, LWRIST = 1, 4, 3, 6
LHAND_ROOT, RHAND_ROOT = 10, 31

assert len(JOINT_NAMES) == NUM_JOINTS and len(PARENTS) == NUM_JOINTS


def as_joints(poses: np.ndarray) -> np.ndarray:
    """Return poses as ``(..., 52, 2)`` float32, accepting the flat PATS ``(..., 104)`` layout.

    Raises:
        PoseError: if the shape is neither ``(..., 104)`` nor ``(..., 52, 2)``.
    """
    arr = np.asarray(poses)
    if arr.shape[-2:] == (NUM_JOINTS, 2):
        return arr.astype(np.float32, copy=False)
    if arr.shape[-1:] == (2 * NUM_JOINTS,):
        lead = arr.shape[:-1]
        return np.swapaxes(arr.reshape(*lead, 2, NUM_JOINTS), -1, -2).astype(np.float32)
    raise PoseError(
        f"poses have shape {arr.shape}; expected (T, 104) in the PATS x-then-y layout or (T, 52, 2)"
    )


def as_flat(poses: np.ndarray) -> np.ndarray:
    """Return poses in the flat PATS ``(..., 104)`` layout (52 x values, then 52 y values)."""
    joints = as_joints(poses)
    return np.swapaxes(joints, -1, -2).reshape(*joints.shape[:-2], 2 * NUM_JOINTS)


def check_finite(poses: np.ndarray, what: str = "poses") -> None:
    """Raise :class:`PoseError` naming the first frame with a NaN or infinite value."""
    arr = np.asarray(poses)
    bad = ~np.isfinite(arr)
    if bad.any():
        frame = int(np.argwhere(bad.reshape(len(bad), -1) if bad.ndim else bad[None])[0][0])
        raise PoseError(
            f"{what} contain {int(bad.sum())} NaN/inf values (first in frame {frame}); "
            "interpolate or drop those frames before use"
        )


def normalize(poses: np.ndarray) -> np.ndarray:
    """Apply the PATS ``pose/normalize`` convention to absolute image keypoints.

    Every joint but the neck becomes relative to the neck, the neck keeps its absolute
    position, and the relative coordinates are scaled per frame so that the RShoulder-Neck
    distance is 167.

    Args:
        poses: ``(T, 52, 2)`` or ``(T, 104)`` absolute keypoints in pixels.

    Returns:
        ``(T, 52, 2)`` float32 normalized poses.

    Raises:
        PoseError: on a bad shape, NaNs, or a frame whose shoulder and neck coincide.
    """
    joints = as_joints(poses).astype(np.float64)
    check_finite(joints)
    rel = joints - joints[..., :1, :]
    shoulder = np.linalg.norm(rel[..., RSHOULDER, :], axis=-1)
    if np.any(shoulder < 1e-6):
        frame = int(np.argwhere(shoulder < 1e-6)[0][0])
        raise PoseError(f"frame {frame} has RShoulder on the neck; the pose cannot be scaled")
    out = rel * (SHOULDER_WIDTH / shoulder)[..., None, None]
    out[..., 0, :] = joints[..., 0, :]
    return out.astype(np.float32)


def neck_relative(poses: np.ndarray) -> np.ndarray:
    """Return ``(..., 52, 2)`` poses with the neck at the origin (the metric frame of SPEC 6)."""
    joints = as_joints(poses).copy()
    joints[..., 0, :] = 0.0
    return joints


def to_model_vector(poses: np.ndarray) -> np.ndarray:
    """Select the 48 model joints of normalized poses: ``(..., 52, 2)`` → ``(..., 96)``.

    The vector holds the 48 x values, then the 48 y values, mirroring the PATS layout.
    The result is not z-normalized; :meth:`PoseStats.encode` does that.
    """
    joints = as_joints(poses)[..., MODEL_JOINTS, :]
    return np.concatenate([joints[..., 0], joints[..., 1]], axis=-1).astype(np.float32)


def from_model_vector(vector: np.ndarray, fill: np.ndarray | None = None) -> np.ndarray:
    """Inverse of :func:`to_model_vector`: ``(..., 96)`` → neck-relative ``(..., 52, 2)``.

    Args:
        vector: model vectors (not z-normalized).
        fill: ``(52, 2)`` values for the masked joints (neck, nose, eyes); zeros when omitted.
    """
    vec = np.asarray(vector, dtype=np.float32)
    if vec.shape[-1] != MODEL_DIM:
        raise PoseError(f"model vectors have last dimension {vec.shape[-1]}, expected {MODEL_DIM}")
    n = len(MODEL_JOINTS)
    out = np.zeros((*vec.shape[:-1], NUM_JOINTS, 2), dtype=np.float32)
    if fill is not None:
        out[...] = np.asarray(fill, dtype=np.float32)
    out[..., 0, :] = 0.0
    out[..., MODEL_JOINTS, 0] = vec[..., :n]
    out[..., MODEL_JOINTS, 1] = vec[..., n:]
    return out


def save_poses_file(
    path: str | Path, poses: np.ndarray, fps: float = FPS, *, speaker: str | None = None
) -> Path:
    """Write poses to a ``.npz`` that :func:`~personalize.data.speaker_dir.load_poses_file` reads.

    The archive holds ``poses`` ((T, 52, 2) float32), ``fps`` (an integer when the rate is a
    whole number) and, when given, ``speaker``: the files ``personalize generate`` writes. The
    file is replaced atomically (a temporary file, fsync, rename), so a reader never sees half
    of it. At 15 fps the round trip is exact; at another rate the loader resamples to 15 fps.

    Args:
        path: the file to write; must end in ``.npz``. Missing parent folders are created.
        poses: ``(T, 52, 2)`` or flat PATS ``(T, 104)`` poses, T >= 1, all finite.
        fps: frame rate of ``poses`` in frames per second; default 15.
        speaker: the speaker's name, stored under ``speaker`` (optional).

    Returns:
        the path written.

    Raises:
        DataError: ``path`` does not end in ``.npz``, or ``fps`` is not a positive number.
        PoseError: a wrong shape, no frames, or NaN/inf values.
    """
    from personalize.storage import atomic_write  # not at the top: poses.py stays light

    target = Path(path)
    if target.suffix.lower() != ".npz":
        raise DataError(f"pose file {str(target)!r} must end in .npz")
    rate = float(fps)
    if not (np.isfinite(rate) and rate > 0):
        raise DataError(f"fps must be positive, got {fps}")
    joints = as_joints(poses)
    if joints.ndim != 3 or len(joints) == 0:
        raise PoseError(f"poses have shape {np.shape(poses)}; expected (T, 52, 2) with T >= 1")
    check_finite(joints)
    arrays: dict[str, np.ndarray] = {
        "poses": joints,
        "fps": np.int64(rate) if rate.is_integer() else np.float64(rate),
    }
    if speaker is not None:
        arrays["speaker"] = np.str_(speaker)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write(target, buffer.getvalue())
    return target


@dataclass(frozen=True)
class PoseStats:
    """Per-dimension z-normalization statistics of the model vector, plus the masked joints.

    Computed once on the source speaker's training data and saved with an agent, so that every
    speaker, strategy and metric uses the same units.

    Attributes:
        mean: ``(96,)`` mean of the model vector.
        std: ``(96,)`` standard deviation (floored at ``1e-3`` to avoid division by zero).
        fill: ``(52, 2)`` mean neck-relative position of every joint; used to fill the masked
            joints (nose, eyes) when decoding.
    """

    mean: np.ndarray
    std: np.ndarray
    fill: np.ndarray

    @classmethod
    def fit(cls, poses: np.ndarray) -> PoseStats:
        """Fit statistics to normalized poses of shape ``(N, 52, 2)`` (any leading dims)."""
        joints = neck_relative(poses).reshape(-1, NUM_JOINTS, 2)
        if len(joints) < 2:
            raise PoseError("need at least 2 pose frames to fit normalization statistics")
        vec = to_model_vector(joints).astype(np.float64)
        return cls(
            mean=vec.mean(0).astype(np.float32),
            std=np.maximum(vec.std(0), 1e-3).astype(np.float32),
            fill=joints.mean(0).astype(np.float32),
        )

    def encode(self, poses: np.ndarray) -> np.ndarray:
        """Normalized poses ``(..., 52, 2)`` → z-normalized model vectors ``(..., 96)``."""
        return ((to_model_vector(poses) - self.mean) / self.std).astype(np.float32)

    def decode(self, z: np.ndarray) -> np.ndarray:
        """z-normalized model vectors ``(..., 96)`` → neck-relative poses ``(..., 52, 2)``."""
        return from_model_vector(np.asarray(z) * self.std + self.mean, fill=self.fill)

    def to_tensors(self) -> dict[str, np.ndarray]:
        """The statistics as named arrays, for safetensors."""
        return {"mean": self.mean, "std": self.std, "fill": self.fill}

    @classmethod
    def from_tensors(cls, tensors: dict[str, np.ndarray]) -> PoseStats:
        """Rebuild statistics saved with :meth:`to_tensors`."""
        try:
            stats = cls(
                mean=np.asarray(tensors["mean"], dtype=np.float32),
                std=np.asarray(tensors["std"], dtype=np.float32),
                fill=np.asarray(tensors["fill"], dtype=np.float32),
            )
        except KeyError as err:
            raise PoseError(f"pose statistics are missing the tensor {err}") from None
        if stats.mean.shape != (MODEL_DIM,) or stats.std.shape != (MODEL_DIM,):
            raise PoseError("pose statistics have the wrong shape")
        return stats
