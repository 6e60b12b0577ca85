"""Motion matching: snap generated gestures to a speaker's own recorded motion.

A generator trained on 2 minutes of a speaker blurs held-out gestures towards the speaker's
average (``docs/results.md``, "Where the limit is"). Motion matching, a standard technique of
character animation, keeps the generator's choice and timing and replaces its motion with the
speaker's real motion: the generated poses are cut into segments of ``L`` frames at a hop of
``L / 2``; each segment is replaced by the real ``L``-frame stretch of the speaker's recordings
nearest to it, and the replacements are overlap-added under Hann weights, so that seams blend.

The distance is the Euclidean distance over the 48 joints the model predicts (the joints PCK
scores; in pose units every joint but the neck is relative to the neck); the neck, nose and
eyes (:data:`~personalize.data.poses.MASKED_JOINTS`) are neither compared nor replaced. The
output is made only of the speaker's recorded poses (and blends of neighbouring ones), so it
can only be as good as the recordings given: pass the speaker's *training* data, never the
data it is scored on.

Measured (``bench/bench_sampling.py``, ``docs/results.md``, "Motion matching", 3 seeds): on
the synthetic corpus it spreads an adapter's wrists by about 0.05 of the truth's spread and
lowers FID (11.4 to 9.1) for 0.003 PCK, and raises cdiffgan's PCK (0.530 to 0.539). It is off
by default: the agent keeps no speaker's poses, so the caller passes the recordings
(:meth:`MotionLibrary.from_experience`). Offline generation only: the server's
``POST /generate`` matches (``personalize serve --match-motion DATA``); live streaming
(:mod:`personalize.streaming`) does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from personalize.data.experience import Experience
from personalize.data.poses import MODEL_JOINTS, NUM_JOINTS, as_joints, check_finite
from personalize.errors import ConfigError, DataError, PoseError

DEFAULT_SEGMENT = 10
"""Frames per matched segment (2/3 s at 15 fps): the shortest of the measured lengths whose
matches no longer jerk (``docs/results.md``, "Motion matching")."""

_JOINTS = np.asarray(MODEL_JOINTS)
_QUERY_CHUNK = 1024  # segments compared at once: bounds the (chunk, K) distance matrix


@dataclass(frozen=True, eq=False)
class MotionLibrary:
    """Every ``segment``-frame stretch (hop 1) of one speaker's recorded poses.

    Attributes:
        segments: ``(K, segment, 48, 2)`` float32 positions of the model's joints (pose units,
            relative to the neck).
        segment: frames per stretch.
        speaker: whose recordings these are, when known; :meth:`personalize.Agent.generate`
            refuses a library of another speaker.
    """

    segments: np.ndarray
    segment: int
    speaker: str | None = None

    def __post_init__(self) -> None:
        shape = (self.segment, len(_JOINTS), 2)
        if self.segments.ndim != 4 or self.segments.shape[1:] != shape or not len(self.segments):
            raise PoseError(
                f"a motion library holds (K, {self.segment}, {len(_JOINTS)}, 2) segments with "
                f"K >= 1; got {self.segments.shape}"
            )

    @classmethod
    def from_poses(
        cls,
        clips: Sequence[np.ndarray],
        segment: int = DEFAULT_SEGMENT,
        speaker: str | None = None,
    ) -> MotionLibrary:
        """A library of the given recordings.

        Args:
            clips: poses of one speaker, each ``(T, 52, 2)`` or ``(T, 104)`` (PATS layout),
                in pose units; stretches never cross from one clip into the next.
            segment: frames per matched stretch, at least 2.
            speaker: the speaker's name, to be checked where the library is used.

        Raises:
            ConfigError: ``segment`` below 2.
            PoseError: a clip with a bad shape or NaNs.
            DataError: no clip has ``segment`` frames.
        """
        if int(segment) != segment or segment < 2:
            raise ConfigError(f"the motion-matching segment must be an integer >= 2, got {segment}")
        segment = int(segment)
        parts = []
        for i, clip in enumerate(clips):
            poses = as_joints(clip)
            if poses.ndim != 3:
                raise PoseError(f"clip {i} has shape {np.shape(clip)}; expected (T, 52, 2)")
            check_finite(poses, f"clip {i}'s poses")
            if len(poses) >= segment:
                joints = poses[:, _JOINTS]
                window = np.lib.stride_tricks.sliding_window_view(joints, segment, axis=0)
                parts.append(np.moveaxis(window, -1, 1))  # (T - L + 1, L, 48, 2)
        if not parts:
            longest = max((len(c) for c in clips), default=0)
            raise DataError(
                f"motion matching needs a recording of at least {segment} frames; the longest "
                f"of {len(clips)} has {longest}"
            )
        segments = np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)
        return cls(segments, segment, speaker)

    @classmethod
    def from_experience(
        cls, experience: Experience, segment: int = DEFAULT_SEGMENT
    ) -> MotionLibrary:
        """A library of every clip of ``experience`` (a speaker's training data)."""
        clips = [clip.poses for clip in experience.clips]
        return cls.from_poses(clips, segment, speaker=experience.speaker)

    def __len__(self) -> int:
        return len(self.segments)

    def check_speaker(self, speaker: str) -> None:
        """Refuse to match ``speaker``'s output to another speaker's recordings.

        Raises:
            ConfigError: the library holds the recordings of a speaker other than ``speaker``.
        """
        if self.speaker not in (None, speaker):
            raise ConfigError(
                f"the motion library holds the recordings of {self.speaker!r}, not of "
                f"{speaker!r}; build it from the training data of {speaker!r}"
            )


def match_motion(poses: np.ndarray, library: MotionLibrary) -> np.ndarray:
    """``poses`` with every half-overlapping segment replaced by its nearest real stretch.

    Args:
        poses: ``(T, 52, 2)`` generated poses, or a batch ``(N, T, 52, 2)``, pose units,
            ``T >= library.segment``.
        library: the speaker's recorded stretches.

    Returns:
        float32 poses of the same shape: the model's joints from the library, the neck, nose
        and eyes as given.

    Raises:
        PoseError: a bad shape or NaNs.
        DataError: fewer than ``library.segment`` frames.
    """
    arr = as_joints(poses)
    if arr.ndim not in (3, 4) or arr.shape[-2:] != (NUM_JOINTS, 2):
        raise PoseError(f"poses have shape {np.shape(poses)}; expected (T, 52, 2) or (N, T, 52, 2)")
    check_finite(arr.reshape(-1, NUM_JOINTS, 2), "poses to match")
    batch = arr[None] if arr.ndim == 3 else arr
    n, t = batch.shape[:2]
    length = library.segment
    if t < length:
        raise DataError(
            f"motion matching with {length}-frame segments needs at least {length} frames, got {t}"
        )
    hop = max(1, length // 2)
    starts = list(range(0, t - length + 1, hop))
    if starts[-1] != t - length:
        starts.append(t - length)

    relative = batch[:, :, _JOINTS].astype(np.float64)  # (N, T, 48, 2)
    lib = library.segments.reshape(len(library), -1).astype(np.float64)
    lib_sq = np.square(lib).sum(axis=1)
    queries = np.stack([relative[:, s : s + length] for s in starts], axis=1)  # (N, S, L, 48, 2)
    flat = queries.reshape(n * len(starts), -1)
    best = np.empty(len(flat), dtype=np.int64)
    for k in range(0, len(flat), _QUERY_CHUNK):
        chunk = flat[k : k + _QUERY_CHUNK]
        # ||q - l||^2 without the constant ||q||^2
        best[k : k + len(chunk)] = (lib_sq[None] - 2.0 * chunk @ lib.T).argmin(axis=1)
    chosen = library.segments[best].reshape(n, len(starts), length, len(_JOINTS), 2)

    weights = np.hanning(length + 2)[1:-1]  # positive at every frame of a segment
    summed = np.zeros_like(relative)
    total = np.zeros(t)
    for i, s in enumerate(starts):
        summed[:, s : s + length] += weights[None, :, None, None] * chosen[:, i]
        total[s : s + length] += weights
    out = batch.astype(np.float32).copy()
    out[:, :, _JOINTS] = summed / total[None, :, None, None]
    return out[0] if arr.ndim == 3 else out


__all__ = ["DEFAULT_SEGMENT", "MotionLibrary", "match_motion"]
