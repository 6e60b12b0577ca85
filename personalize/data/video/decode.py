"""Reading a video file with PyAV: its frames (every ``stride``-th, as RGB) and its audio track.

PyAV's wheels carry FFmpeg, so nothing else is installed. Everything that can go wrong with a
file a user hands us becomes one :mod:`personalize.errors` exception naming the file: it does
not exist, it is not a media file (a text file named ``.mp4``), it has no video stream or no
audio track, or it is truncated (fewer frames decode than the container announces).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from personalize.errors import AudioError, DataError, PersonalizeError

INSTALL_HINT = 'pip install "personalize[video]"'

TRUNCATED_FRACTION = 0.9
"""A video whose decoded frames cover less than this fraction of its declared length is
refused as truncated."""


class VideoDependencyError(PersonalizeError, ImportError):
    """PyAV or MediaPipe, needed to read videos, is not installed."""


def require_av() -> Any:
    """Import PyAV or explain how to install it."""
    try:
        import av
    except ImportError as err:
        raise VideoDependencyError(
            f"reading videos needs PyAV ({err}); install it with: {INSTALL_HINT}"
        ) from None
    return av


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video.

    Attributes:
        path: the file.
        width, height: frame size in pixels.
        fps: average frame rate of the video stream.
        duration: declared duration of the video stream in seconds (0 when unknown).
        frames: declared number of frames (0 when unknown).
        has_audio: whether the file has an audio stream.
    """

    path: Path
    width: int
    height: int
    fps: float
    duration: float
    frames: int
    has_audio: bool


def _open(path: Path) -> Any:
    av = require_av()
    if not path.is_file():
        raise DataError(f"video file {str(path)!r} does not exist")
    try:
        return av.open(str(path))
    except av.error.FFmpegError as err:
        raise DataError(
            f"video file {str(path)!r} is not a readable video ({_reason(err)}); "
            "pass an MP4, MOV, MKV, AVI or WebM file"
        ) from None


def _reason(err: Exception) -> str:
    return getattr(err, "strerror", None) or str(err) or type(err).__name__


def probe(path: str | Path) -> VideoInfo:
    """Read a video's size, rate and duration without decoding it.

    Raises:
        DataError: the file is missing, not a media file, or has no video stream.
    """
    p = Path(path)
    with _open(p) as container:
        if not container.streams.video:
            kinds = ", ".join(sorted({s.type for s in container.streams})) or "no streams"
            raise DataError(f"{str(p)!r} has no video stream (it holds {kinds})")
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.guessed_rate or stream.base_rate
        fps = float(rate) if rate else 0.0
        if not (math.isfinite(fps) and fps > 0):
            raise DataError(f"video {str(p)!r} does not state a frame rate")
        if stream.duration is not None and stream.time_base is not None:
            duration = float(stream.duration * stream.time_base)
        elif container.duration is not None:
            duration = container.duration / 1_000_000
        else:
            duration = 0.0
        return VideoInfo(
            path=p,
            width=int(stream.codec_context.width),
            height=int(stream.codec_context.height),
            fps=fps,
            duration=max(duration, 0.0),
            frames=int(stream.frames or 0),
            has_audio=bool(container.streams.audio),
        )


def iter_frames(info: VideoInfo, stride: int = 1) -> Iterator[tuple[float, np.ndarray]]:
    """Yield ``(time in seconds, (H, W, 3) uint8 RGB)`` for every ``stride``-th frame.

    Every frame is decoded (a compressed stream cannot skip), but only the kept ones are
    converted to RGB. Times are relative to the video stream's start.

    Raises:
        DataError: the stream breaks off with a decoding error, or the decoded frames cover
            less than 90 % of the declared duration (a truncated file).
    """
    av = require_av()
    with _open(info.path) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        start = _start_time(stream)
        last = 0.0
        count = 0
        try:
            for i, frame in enumerate(container.decode(stream)):
                time = float(frame.time) - start if frame.time is not None else i / info.fps
                last = time
                count += 1
                if i % stride == 0:
                    yield last, frame.to_ndarray(format="rgb24")
        except av.error.FFmpegError as err:
            raise DataError(
                f"video {str(info.path)!r} is truncated or corrupt: decoding stopped after "
                f"{count} frames ({last:.2f} s) with {_reason(err)}"
            ) from None
    covered = (count / info.fps) if count else 0.0
    if count == 0 or (info.duration > 0 and covered < TRUNCATED_FRACTION * info.duration):
        raise DataError(
            f"video {str(info.path)!r} is truncated: {count} frames ({covered:.2f} s) decode of "
            f"the {info.duration:.2f} s it declares"
        )


def read_audio(info: VideoInfo, sample_rate: int) -> tuple[np.ndarray, float]:
    """The audio track as mono float32 at ``sample_rate`` Hz, and its start time in seconds
    relative to the video's first frame.

    Raises:
        AudioError: the file has no audio track, or it does not decode.
    """
    av = require_av()
    if not info.has_audio:
        raise AudioError(
            f"video {str(info.path)!r} has no audio track; the speaker's speech is needed to "
            "learn their gestures"
        )
    with _open(info.path) as container:
        video_start = _start_time(container.streams.video[0])
        stream = container.streams.audio[0]
        resampler = av.AudioResampler(format="flt", layout="mono", rate=sample_rate)
        chunks: list[np.ndarray] = []
        start: float | None = None
        try:
            for frame in container.decode(stream):
                if start is None and frame.time is not None:
                    start = float(frame.time)
                for out in resampler.resample(frame):
                    chunks.append(out.to_ndarray().reshape(-1))
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray().reshape(-1))
        except av.error.FFmpegError as err:
            raise AudioError(
                f"the audio track of {str(info.path)!r} does not decode ({_reason(err)})"
            ) from None
    if not chunks:
        raise AudioError(f"the audio track of {str(info.path)!r} holds no samples")
    wave = np.concatenate(chunks).astype(np.float32, copy=False)
    offset = (start if start is not None else video_start) - video_start
    return wave, offset


def _start_time(stream: Any) -> float:
    if stream.start_time is not None and stream.time_base is not None:
        return float(stream.start_time * stream.time_base)
    return 0.0
