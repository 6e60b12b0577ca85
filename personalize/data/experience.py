"""Experiences: paired speech features and poses of one speaker (SPEC 2.5).

An :class:`Experience` is a list of :class:`Clip` s, each a continuous stretch of one speaker's
audio features and poses (and optional frame-aligned text features). Training windows never
cross clip boundaries, and train/test splits are made of whole clips, so a test window can
never overlap a training window in time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from personalize.data.audio import AUDIO_FPS, N_MELS, audio_frames_for
from personalize.data.poses import FPS, NUM_JOINTS, as_joints, check_finite
from personalize.errors import DataError, PoseError

WINDOW = 64
"""Pose frames per training window (4.27 s at 15 fps)."""

HOP = 5
"""Hop between training windows, in pose frames."""

AUDIO_WINDOW = audio_frames_for(WINDOW, FPS)
"""Audio feature frames paired with one 64-frame pose window (427)."""

DURATION_TOLERANCE_S = 0.25
"""Largest accepted gap between a clip's audio and pose durations, in seconds."""


MAX_FEATURE_MAGNITUDE = 1e6
"""Largest accepted absolute value of an audio feature. ``log_mel_400`` lies within about ±30;
the bound is loose on purpose (callers may pass their own features) and only refuses values
that would overflow the model's float32 arithmetic."""

MAX_POSE_MAGNITUDE = 1e6
"""Largest accepted absolute pose coordinate, in PATS pose units (shoulder width 167; the neck's
absolute position is in pixels of frames up to a few thousand wide)."""


def _check_count(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise DataError(f"{name} must be a positive whole number of frames, got {value!r}")


def audio_span(audio: np.ndarray, start: int, length: int) -> np.ndarray:
    """Audio feature frames covering pose frames ``[start, start + length)``, edge-padded."""
    a0 = round(start * AUDIO_FPS / FPS)
    n = audio_frames_for(length, FPS)
    span = audio[a0 : a0 + n]
    if len(span) < n:
        fill = audio[-1:] if len(audio) else np.zeros((1, N_MELS), np.float32)
        span = np.concatenate([span, np.repeat(fill, n - len(span), axis=0)])
    return span


@dataclass(frozen=True)
class Clip:
    """A continuous stretch of paired data of one speaker.

    Attributes:
        audio: ``(T_a, 64)`` float32 ``log_mel_400`` features at 100 fps.
        poses: ``(T, 52, 2)`` float32 normalized poses at 15 fps (PATS ``pose/normalize``).
        text: optional ``(T, D)`` float32 text features aligned with the pose frames.
        name: where the clip came from (file, interval id), for messages.
    """

    audio: np.ndarray
    poses: np.ndarray
    text: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        audio = np.asarray(self.audio, dtype=np.float32)
        poses = as_joints(self.poses)
        where = f" in clip {self.name!r}" if self.name else ""
        if audio.ndim != 2 or audio.shape[1] != N_MELS:
            raise DataError(f"audio features have shape {audio.shape}{where}; expected (T_a, 64)")
        if not np.all(np.isfinite(audio)):
            raise DataError(f"audio features contain NaN/inf values{where}")
        if audio.size and np.abs(audio).max() > MAX_FEATURE_MAGNITUDE:
            raise DataError(
                f"audio features reach {float(np.abs(audio).max()):.3g}{where}; log_mel_400 "
                f"features lie within about ±30 (at most {MAX_FEATURE_MAGNITUDE:g} accepted)"
            )
        if poses.ndim != 3:
            raise PoseError(f"poses{where} have shape {poses.shape}; expected (T, 52, 2)")
        check_finite(poses, what=f"poses{where}")
        if len(poses) == 0:
            raise PoseError(f"clip{where} has no pose frames")
        if np.abs(poses).max() > MAX_POSE_MAGNITUDE:
            raise PoseError(
                f"poses{where} reach {float(np.abs(poses).max()):.3g} pose units; normalized "
                f"PATS poses lie within a few hundred (at most {MAX_POSE_MAGNITUDE:g} accepted). "
                "Normalize absolute keypoints with personalize.data.poses.normalize first"
            )
        gap = abs(len(audio) / AUDIO_FPS - len(poses) / FPS)
        if gap > DURATION_TOLERANCE_S:
            raise DataError(
                f"audio and poses disagree in duration{where}: audio {len(audio) / AUDIO_FPS:.2f} s"
                f", poses {len(poses) / FPS:.2f} s ({len(poses)} frames at {FPS} fps)"
            )
        text = self.text
        if text is not None:
            text = np.asarray(text, dtype=np.float32)
            if text.ndim != 2 or len(text) != len(poses):
                raise DataError(
                    f"text features have shape {text.shape}{where}; expected ({len(poses)}, D)"
                )
        object.__setattr__(self, "audio", audio)
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "text", text)

    @property
    def num_frames(self) -> int:
        """Number of pose frames."""
        return len(self.poses)

    def audio_span(self, start: int, length: int) -> np.ndarray:
        """Audio frames covering pose frames ``[start, start + length)``, edge-padded."""
        return audio_span(self.audio, start, length)

    def crop(self, start: int, stop: int) -> Clip:
        """The sub-clip of pose frames ``[start, stop)`` with its audio (and text)."""
        a0 = round(start * AUDIO_FPS / FPS)
        a1 = min(len(self.audio), a0 + audio_frames_for(stop - start, FPS))
        return Clip(
            audio=self.audio[a0:a1],
            poses=self.poses[start:stop],
            text=None if self.text is None else self.text[start:stop],
            name=f"{self.name}[{start}:{stop}]",
        )


@dataclass(frozen=True)
class Windows:
    """A batch of aligned training windows.

    Attributes:
        audio: ``(N, 427, 64)`` audio features.
        poses: ``(N, 64, 52, 2)`` normalized poses.
        text: ``(N, 64, D)`` text features, or None.
    """

    audio: np.ndarray
    poses: np.ndarray
    text: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.audio)

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays."""
        return sum(a.nbytes for a in (self.audio, self.poses, self.text) if a is not None)


@dataclass(frozen=True)
class Experience:
    """The paired data of one speaker for one learning step.

    Attributes:
        speaker: the speaker's name.
        clips: continuous stretches of data; windows never cross them.
        source: where the data came from (a folder, a PATS root, "synthetic"), for the registry.
    """

    speaker: str
    clips: tuple[Clip, ...] = field(default_factory=tuple)
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "clips", tuple(self.clips))
        dims = {c.text.shape[1] for c in self.clips if c.text is not None}
        has_text = {c.text is not None for c in self.clips}
        if len(dims) > 1 or len(has_text) > 1:
            raise DataError(f"experience of {self.speaker!r} mixes clips with and without text")

    @classmethod
    def from_arrays(
        cls,
        speaker: str,
        audio: np.ndarray,
        poses: np.ndarray,
        text: np.ndarray | None = None,
        source: str = "arrays",
    ) -> Experience:
        """An experience of one clip from ``(T_a, 64)`` features and ``(T, 52, 2)`` poses."""
        return cls(speaker, (Clip(audio, poses, text, name=source),), source=source)

    @property
    def num_frames(self) -> int:
        """Total pose frames over all clips."""
        return sum(c.num_frames for c in self.clips)

    @property
    def duration(self) -> float:
        """Duration in seconds (pose frames / 15)."""
        return self.num_frames / FPS

    @property
    def has_text(self) -> bool:
        """Whether the clips carry text features."""
        return bool(self.clips) and self.clips[0].text is not None

    @property
    def text_dim(self) -> int:
        """Dimension of the text features (0 without text)."""
        return int(self.clips[0].text.shape[1]) if self.has_text else 0

    def __repr__(self) -> str:
        return (
            f"Experience(speaker={self.speaker!r}, clips={len(self.clips)}, "
            f"frames={self.num_frames}, duration={self.duration:.1f}s)"
        )

    def _window_starts(self, length: int, hop: int) -> list[tuple[int, int]]:
        _check_count("length", length)
        _check_count("hop", hop)
        return [
            (ci, s)
            for ci, clip in enumerate(self.clips)
            for s in range(0, clip.num_frames - length + 1, hop)
        ]

    def num_windows(self, length: int = WINDOW, hop: int = HOP) -> int:
        """Number of training windows of ``length`` frames at ``hop``."""
        return len(self._window_starts(length, hop))

    def windows(self, length: int = WINDOW, hop: int = HOP) -> Windows:
        """All windows of ``length`` pose frames with a hop of ``hop`` frames, inside clips.

        Raises:
            DataError: if no clip is at least ``length`` frames long.
        """
        starts = self._window_starts(length, hop)
        if not starts:
            raise DataError(
                f"experience of {self.speaker!r} has no clip of {length} frames "
                f"({length / FPS:.1f} s); longest is "
                f"{max((c.num_frames for c in self.clips), default=0)} frames"
            )
        audio = np.stack([self.clips[c].audio_span(s, length) for c, s in starts])
        poses = np.stack([self.clips[c].poses[s : s + length] for c, s in starts])
        text = None
        if self.has_text:
            text = np.stack([self.clips[c].text[s : s + length] for c, s in starts])
        return Windows(audio=audio, poses=poses, text=text)

    def chunks(self, length: int = WINDOW) -> list[tuple[int, int]]:
        """Non-overlapping ``length``-frame chunks as ``(clip index, start frame)`` pairs."""
        return self._window_starts(length, length)

    def _from_chunks(self, chosen: Iterable[tuple[int, int]], length: int) -> Experience:
        # Adjacent chosen chunks of one clip merge back into a continuous clip.
        clips: list[Clip] = []
        run: tuple[int, int, int] | None = None  # clip, start, stop
        for ci, s in sorted(chosen):
            if run and run[0] == ci and run[2] == s:
                run = (ci, run[1], s + length)
                continue
            if run:
                clips.append(self.clips[run[0]].crop(run[1], run[2]))
            run = (ci, s, s + length)
        if run:
            clips.append(self.clips[run[0]].crop(run[1], run[2]))
        return Experience(self.speaker, tuple(clips), source=self.source)

    def subset(self, minutes: float, seed: int = 0, length: int = WINDOW) -> Experience:
        """A low-resource subset of whole ``length``-frame windows, drawn deterministically.

        ``minutes=2`` gives 28 windows (≈ 119 s), ``0.5`` gives 7, ``10`` gives 140.
        Windows are drawn without overlap; adjacent draws are merged into one clip.

        Raises:
            DataError: if the experience holds fewer windows than asked for.
        """
        return self._from_chunks(self.subset_chunks(minutes, seed, length), length)

    def subset_chunks(
        self, minutes: float, seed: int = 0, length: int = WINDOW
    ) -> list[tuple[int, int]]:
        """The ``(clip index, start frame)`` chunks :meth:`subset` draws, in draw order.

        Raises:
            DataError: as :meth:`subset`.
        """
        if isinstance(minutes, bool) or not isinstance(minutes, int | float | np.number):
            raise DataError(f"minutes must be a number, got {type(minutes).__name__}")
        if not (np.isfinite(minutes) and minutes > 0):
            raise DataError(f"minutes must be a finite positive number, got {minutes}")
        _check_count("length", length)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise DataError(f"seed must be a non-negative integer, got {seed!r}")
        # Whole windows that fit in the duration (floor): 2 min → 28, 0.5 → 7, 10 → 140.
        wanted = max(1, math.floor(minutes * 60 * FPS / length + 1e-6))
        chunks = self.chunks(length)
        if len(chunks) < wanted:
            raise DataError(
                f"experience of {self.speaker!r} has {len(chunks)} windows of {length} frames "
                f"({self.duration / 60:.2f} min); {minutes} min needs {wanted}"
            )
        rng = np.random.default_rng(seed)
        picked = rng.choice(len(chunks), size=wanted, replace=False)
        return [chunks[i] for i in picked]

    def split(
        self, test_fraction: float = 0.2, seed: int = 0, length: int = WINDOW
    ) -> tuple[Experience, Experience]:
        """Split into (train, test) of whole ``length``-frame chunks that never overlap in time.

        Raises:
            DataError: if there are fewer than 2 chunks to split.
        """
        if not 0 < test_fraction < 1:
            raise DataError(f"test_fraction must be in (0, 1), got {test_fraction}")
        chunks = self.chunks(length)
        if len(chunks) < 2:
            raise DataError(
                f"experience of {self.speaker!r} is too short to split: {len(chunks)} windows"
            )
        n_test = min(len(chunks) - 1, max(1, round(len(chunks) * test_fraction)))
        order = np.random.default_rng(seed).permutation(len(chunks))
        test = [chunks[i] for i in order[:n_test]]
        train = [chunks[i] for i in order[n_test:]]
        return self._from_chunks(train, length), self._from_chunks(test, length)

    def concat(self, other: Experience) -> Experience:
        """Both experiences' clips as one experience (same speaker)."""
        if other.speaker != self.speaker:
            raise DataError(f"cannot join experiences of {self.speaker!r} and {other.speaker!r}")
        return Experience(self.speaker, self.clips + other.clips, source=self.source)

    def audio_statistics(self, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """Per-band mean and standard deviation of every audio frame of every clip.

        Args:
            eps: floor of the standard deviation, so that a constant band z-normalizes to 0
                instead of dividing by zero.

        Returns:
            ``(64,)`` float64 mean and ``(64,)`` float64 standard deviation.

        Raises:
            DataError: the experience has no audio frame.
        """
        count = sum(len(c.audio) for c in self.clips)
        if count == 0:
            raise DataError(f"experience of {self.speaker!r} has no audio frames")
        total = sum(c.audio.astype(np.float64).sum(0) for c in self.clips)
        squares = sum(np.square(c.audio.astype(np.float64)).sum(0) for c in self.clips)
        mean = total / count
        std = np.sqrt(np.maximum(squares / count - mean**2, 0.0))
        return mean, np.maximum(std, eps)

    def all_poses(self) -> np.ndarray:
        """Every pose frame of every clip, ``(T, 52, 2)``."""
        if not self.clips:
            return np.zeros((0, NUM_JOINTS, 2), np.float32)
        return np.concatenate([c.poses for c in self.clips])


def concat_windows(parts: Sequence[Windows]) -> Windows:
    """Stack window batches (text kept only when every part has it)."""
    text = None
    if parts and all(p.text is not None for p in parts):
        text = np.concatenate([p.text for p in parts])
    return Windows(
        audio=np.concatenate([p.audio for p in parts]),
        poses=np.concatenate([p.poses for p in parts]),
        text=text,
    )
