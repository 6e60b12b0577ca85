"""Motion matching: snap generated gestures to a speaker's own recorded motion.

A generator trained on 2 minutes of a speaker blurs held-out gestures towards the speaker's
average (``docs/results.md``, "Where the limit is"). Motion matching, a standard technique of
character animation, keeps the generator's choice and timing and replaces its motion with the
speaker's real motion: the generated poses are cut into segments of ``L`` frames at a hop of
``L / 2``; each segment is replaced by the real ``L``-frame stretch of the speaker's recordings
nearest to it, and the replacements are overlap-added under Hann weights, so that seams blend.

The distance is the Euclidean distance over the 48 joints the model predicts (the joints PCK
scores; in pose units every joint but the neck is relative to the neck); the neck, nose and
eyes (:data:`~personalize.data.poses.MASKED_JOINTS`) are neither compared nor replaced.

With ``audio_weight`` w > 0 (:meth:`MotionLibrary.from_experience`) the cost also compares the
speech: a segment's cost is ``|Δpose|² / (σ² · 96 L) + w · |Δaudio|² / (64 L)``, where σ² is
the library's mean per-coordinate pose variance and the audio is the log-mel features averaged
over each pose frame (:func:`frame_audio`), z-normalized per band with the training data's
statistics. Both terms are then per-coordinate mean squares in units of their own spread, so
w = 1 weighs a standard deviation of speech like one of motion. Among stretches that move
alike, the one recorded over speech like the query's wins. w = 0 is the pose-only match. The
output is made only of the speaker's recorded poses (and blends of neighbouring ones), so it
can only be as good as the recordings given: pass the speaker's *training* data, never the
data it is scored on.

Measured (``bench/bench_sampling.py``, ``docs/results.md``, "Motion matching", 3 seeds): on
the synthetic corpus it spreads an adapter's wrists by about 0.05 of the truth's spread and
lowers FID (11.4 to 9.1) for 0.003 PCK, and raises cdiffgan's PCK (0.530 to 0.539); the audio
term at w = 0.5 adds about 0.02 of spread and 0.005 of grounding gap (twentieth session,
"Motion matching with speech in the cost"). It is off
by default: the agent keeps no speaker's poses, so the caller passes the recordings
(:meth:`MotionLibrary.from_experience`). Offline generation only: the server's
``POST /generate`` matches (``personalize serve --match-motion DATA``); live streaming
(:mod:`personalize.streaming`) does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from personalize.data.audio import N_MELS
from personalize.data.experience import Experience
from personalize.data.poses import MODEL_JOINTS, NUM_JOINTS, as_joints, check_finite
from personalize.errors import ConfigError, DataError, PoseError

DEFAULT_SEGMENT = 10
"""Frames per matched segment (2/3 s at 15 fps): the shortest of the measured lengths whose
matches no longer jerk (``docs/results.md``, "Motion matching")."""

DEFAULT_AUDIO_WEIGHT = 0.5
"""Weight of the speech term in the matching cost (see the module docstring; 0: poses only).
Chosen on the synthetic benchmark's held-out scores and checked on the check corpus of real
speakers' statistics (``docs/results.md``, "Motion matching with speech in the cost")."""

AUDIO_EPS = 1e-6
"""Floor of a band's standard deviation when the library z-normalizes its speech."""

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
        audio_weight: weight of the speech term of the cost (0: poses only).
        audio: ``(K, segment, 64)`` float32 z-normalized speech of each stretch
            (:func:`frame_audio`); required when ``audio_weight > 0``.
        audio_mean, audio_std: ``(64,)`` per-band statistics ``audio`` was normalized with,
            applied to the query's speech as well.
    """

    segments: np.ndarray
    segment: int
    speaker: str | None = None
    audio_weight: float = 0.0
    audio: np.ndarray | None = None
    audio_mean: np.ndarray | None = None
    audio_std: np.ndarray | None = None

    def __post_init__(self) -> None:
        shape = (self.segment, len(_JOINTS), 2)
        if self.segments.ndim != 4 or self.segments.shape[1:] != shape or not len(self.segments):
            raise PoseError(
                f"a motion library holds (K, {self.segment}, {len(_JOINTS)}, 2) segments with "
                f"K >= 1; got {self.segments.shape}"
            )
        weight = self.audio_weight
        _check_audio_weight(weight)
        if weight == 0:
            return
        audio_shape = (len(self.segments), self.segment, N_MELS)
        if self.audio is None or self.audio.shape != audio_shape:
            got = None if self.audio is None else self.audio.shape
            raise DataError(
                f"a motion library with audio_weight {weight:g} needs the speech of its "
                f"stretches, {audio_shape}; got {got} (build it with from_experience)"
            )
        for name in ("audio_mean", "audio_std"):
            value = getattr(self, name)
            if value is None or np.shape(value) != (N_MELS,):
                raise DataError(f"a motion library with speech needs {name} of shape (64,)")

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
        cls,
        experience: Experience,
        segment: int = DEFAULT_SEGMENT,
        audio_weight: float = DEFAULT_AUDIO_WEIGHT,
    ) -> MotionLibrary:
        """A library of every clip of ``experience`` (a speaker's training data).

        Args:
            experience: the speaker's recordings (their poses, and their speech when
                ``audio_weight > 0``).
            segment: frames per matched stretch, at least 2.
            audio_weight: weight of the speech term of the cost (module docstring); 0 matches
                on poses alone.

        Raises:
            ConfigError: ``segment`` below 2 or a negative ``audio_weight``.
            PoseError, DataError: as :meth:`from_poses`.
        """
        clips = [clip.poses for clip in experience.clips]
        poses_only = cls.from_poses(clips, segment, speaker=experience.speaker)
        _check_audio_weight(audio_weight)  # before the speech is pooled for nothing
        if audio_weight == 0:
            return poses_only
        mean, std = experience.audio_statistics(AUDIO_EPS)
        parts = []
        for clip in experience.clips:
            if clip.num_frames >= poses_only.segment:
                speech = (frame_audio(clip.audio, clip.num_frames) - mean) / std
                window = np.lib.stride_tricks.sliding_window_view(speech, segment, axis=0)
                parts.append(np.moveaxis(window, -1, 1))  # (T - L + 1, L, 64)
        audio = np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)
        return cls(poses_only.segments, poses_only.segment, experience.speaker,
                   float(audio_weight), audio, mean, std)  # fmt: skip

    def __len__(self) -> int:
        return len(self.segments)

    @cached_property
    def _search(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """The candidates as :func:`match_motion` compares them, made once per library:
        ``(K, D)`` float64 vectors, their squared norms, and the scales of the pose and speech
        coordinates (both terms as mean squares over their coordinates, in units of their own
        spread; 1 and 0 for a poses-only library, whose distance is the plain one)."""
        poses = self.segments.reshape(len(self), -1).astype(np.float64)
        if self.audio_weight == 0:
            return poses, np.square(poses).sum(axis=1), 1.0, 0.0
        spread = max(float(poses.var(axis=0).mean()), 1e-12)
        pose_scale = 1.0 / np.sqrt(spread * poses.shape[1])
        speech_scale = float(np.sqrt(self.audio_weight / (self.segment * N_MELS)))
        speech = self.audio.reshape(len(self), -1).astype(np.float64)
        vectors = np.concatenate([pose_scale * poses, speech_scale * speech], axis=1)
        return vectors, np.square(vectors).sum(axis=1), pose_scale, speech_scale

    def summary(self) -> dict[str, float | int]:
        """What a report says of the library: segment length, candidates, speech weight."""
        return {"segment": self.segment, "candidates": len(self), "audio_weight": self.audio_weight}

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


def _check_audio_weight(weight: float) -> None:
    """Refuse a speech weight that is not a finite number >= 0 (ConfigError, naming it)."""
    if isinstance(weight, bool) or not np.isfinite(weight) or weight < 0:
        raise ConfigError(f"the matching audio weight must be a number >= 0, got {weight!r}")


def frame_audio(audio: np.ndarray, frames: int) -> np.ndarray:
    """The speech of each of ``frames`` pose frames: ``audio`` averaged over its share.

    The ``T_a`` audio frames are split at ``round(linspace(0, T_a, frames + 1))``, which for a
    427-frame evaluation window of 64 pose frames is the retrieval baseline's pooling
    (:data:`personalize.baselines.POOL_EDGES`). Every pose frame gets at least one audio frame.

    Args:
        audio: ``(T_a, 64)`` log-mel features paired with the poses (100 fps).
        frames: number of pose frames, at least 1.

    Returns:
        ``(frames, 64)`` float64 features.
    """
    audio = np.asarray(audio, dtype=np.float64)
    if audio.ndim != 2 or audio.shape[1] != N_MELS or not len(audio):
        raise DataError(f"speech to match has shape {audio.shape}; expected (T_a, 64), T_a >= 1")
    edges = np.round(np.linspace(0, len(audio), frames + 1)).astype(np.int64)
    stop = np.maximum(edges[1:], np.minimum(edges[:-1] + 1, len(audio)))
    start = np.minimum(edges[:-1], stop - 1)
    cum = np.concatenate([np.zeros((1, N_MELS)), np.cumsum(audio, axis=0)])
    return (cum[stop] - cum[start]) / (stop - start)[:, None]


def _speech_queries(
    audio: np.ndarray | None, batch_shape: tuple[int, int], library: MotionLibrary
) -> np.ndarray:
    """``(N, T, 64)`` z-normalized speech of each frame of the ``(N, T)`` poses to match."""
    n, t = batch_shape
    if audio is None:
        raise ConfigError(
            f"this motion library weighs speech (audio_weight {library.audio_weight:g}): pass "
            "the audio features the poses were generated from, or build the library with "
            "audio_weight=0"
        )
    arr = np.asarray(audio)
    batch = arr[None] if arr.ndim == 2 else arr
    if batch.ndim != 3 or len(batch) != n or batch.shape[2] != N_MELS:
        expected = "(T_a, 64)" if n == 1 else f"({n}, T_a, 64) for {n} pose sequences"
        raise DataError(f"speech to match has shape {arr.shape}; expected {expected}")
    if not np.all(np.isfinite(batch)):
        raise DataError("speech to match contains NaN/inf values")
    speech = np.stack([frame_audio(a, t) for a in batch])
    return (speech - library.audio_mean) / library.audio_std


def match_motion(
    poses: np.ndarray, library: MotionLibrary, audio: np.ndarray | None = None
) -> np.ndarray:
    """``poses`` with every half-overlapping segment replaced by its nearest real stretch.

    Args:
        poses: ``(T, 52, 2)`` generated poses, or a batch ``(N, T, 52, 2)``, pose units,
            ``T >= library.segment``.
        library: the speaker's recorded stretches.
        audio: the ``(T_a, 64)`` log-mel features the poses were generated from (a batch:
            ``(N, T_a, 64)``); needed when ``library.audio_weight > 0``, unused otherwise.

    Returns:
        float32 poses of the same shape: the model's joints from the library, the neck, nose
        and eyes as given.

    Raises:
        PoseError: a bad shape or NaNs.
        DataError: fewer than ``library.segment`` frames, or speech of a bad shape.
        ConfigError: no ``audio`` for a library that weighs speech.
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
    queries = np.stack([relative[:, s : s + length] for s in starts], axis=1)  # (N, S, L, 48, 2)
    flat = queries.reshape(n * len(starts), -1)
    lib, lib_sq, pose_scale, speech_scale = library._search
    if library.audio_weight > 0:
        speech = _speech_queries(audio, (n, t), library)  # (N, T, 64)
        spoken = np.stack([speech[:, s : s + length] for s in starts], axis=1)
        flat = np.concatenate(
            [pose_scale * flat, speech_scale * spoken.reshape(len(flat), -1)], axis=1
        )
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


__all__ = [
    "DEFAULT_AUDIO_WEIGHT",
    "DEFAULT_SEGMENT",
    "MotionLibrary",
    "frame_audio",
    "match_motion",
]
