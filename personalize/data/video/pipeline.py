"""Video file → poses, confidences, audio features and a quality report → :class:`Experience`.

The steps, each in its own module:

1. :mod:`.decode`: PyAV reads every ``stride``-th frame (the stride keeps the analysed rate at
   or above 15 fps: 3 for 50 fps, 2 for 30 fps) and the audio track at 16 kHz mono;
2. :mod:`.landmarks`: MediaPipe Holistic finds the pose and both hands in each analysed frame;
3. :mod:`.tracking`: detections are linked into tracks and one person kept; short dropouts
   of the body are interpolated, a long one is refused, naming the stretch; the stretches
   before the person appears and after they leave are trimmed;
4. :mod:`.mapping`: the landmarks become the 52 PATS joints (hands: short gaps interpolated
   relative to the wrist, long ones laid out from the pose model's coarse hand points);
5. the PATS ``pose/normalize`` convention, then resampling to 15 fps, and ``log_mel_400``
   features of the audio over the same span.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from personalize.data.audio import SAMPLE_RATE, audio_features
from personalize.data.experience import Clip, Experience
from personalize.data.poses import FPS, RSHOULDER, normalize
from personalize.data.speaker_dir import resample_poses
from personalize.data.video import decode
from personalize.data.video.landmarks import LANDMARKERS, FrameLandmarks
from personalize.data.video.mapping import (
    HAND_LANDMARKS,
    MP_LEFT_INDEX,
    MP_LEFT_PINKY,
    MP_LEFT_SHOULDER,
    MP_LEFT_THUMB,
    MP_LEFT_WRIST,
    MP_RIGHT_INDEX,
    MP_RIGHT_PINKY,
    MP_RIGHT_SHOULDER,
    MP_RIGHT_THUMB,
    MP_RIGHT_WRIST,
    POSE_LANDMARKS,
    assign_hands,
    coarse_hand,
    pats_from_mediapipe,
)
from personalize.data.video.quality import VideoQuality
from personalize.data.video.tracking import GapTooLong, fill_gaps, runs, select_person
from personalize.errors import ConfigError, DataError, PoseError

MAX_GAP_S = 0.5
"""Longest dropout of the body that is filled by interpolation, in seconds (default)."""

MIN_DURATION_S = 1.0
"""Shortest stretch with the person in view that makes a clip, in seconds."""

_UPPER_BODY = slice(0, 25)  # face, arms, hands and hips: what a talking-head video shows


@dataclass(frozen=True)
class TrackedPoses:
    """One person's landmarks over the analysed frames of the kept span, gaps filled.

    Attributes:
        pixels: ``(N, 52, 2)`` absolute PATS keypoints in pixels, at the analysis rate.
        confidence: ``(N, 52)`` per-joint confidence (0 where filled).
        first: index of the first kept analysed frame (frames before it were trimmed).
        stats: the counts the quality report needs.
    """

    pixels: np.ndarray
    confidence: np.ndarray
    first: int
    stats: dict[str, int]


def person_box(pose: np.ndarray, visibility: np.ndarray) -> tuple[float, float, float]:
    """``center_x, center_y, size`` of a detected body: the box of its visible upper body."""
    pts, vis = pose[_UPPER_BODY], visibility[_UPPER_BODY]
    if (vis >= 0.5).sum() >= 3:
        pts = pts[vis >= 0.5]
    lo, hi = pts.min(0), pts.max(0)
    return float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), float(max(hi - lo))


def _stretch(start: int, stop: int, fps: float, first: int = 0) -> str:
    a, b = (start + first) / fps, (stop + first) / fps
    return f"{a:.2f} s to {b:.2f} s (analysed frames {start + first}-{stop + first - 1})"


def _hand_track(
    hands: list[np.ndarray | None],
    pose: np.ndarray,
    wrist: int,
    pinky: int,
    index: int,
    thumb: int,
    max_gap: int,
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """One side's hand over the kept frames: ``(N, 21, 2)`` points, ``(N,)`` confidence,
    frames seen, frames laid out from the body."""
    n = len(hands)
    seen = np.array([h is not None for h in hands])
    rel = np.zeros((n, HAND_LANDMARKS, 2))
    for t, h in enumerate(hands):
        if h is not None:
            rel[t] = h - pose[t, wrist]
    out = pose[:, wrist, None, :] + rel
    coarse = ~seen
    if seen.any():
        t_all = np.arange(n, dtype=np.float64)
        short = np.zeros(n, dtype=bool)
        for start, stop in runs(~seen):
            if stop - start <= max_gap:
                short[start:stop] = True
        if short.any():  # interpolate the hand's shape relative to the moving wrist
            flat = rel.reshape(n, -1)
            for k in range(flat.shape[1]):
                flat[short, k] = np.interp(t_all[short], t_all[seen], flat[seen, k])
            out[short] = pose[short, wrist, None, :] + rel[short]
        coarse = ~seen & ~short
    if coarse.any():
        out[coarse] = coarse_hand(
            pose[coarse, wrist], pose[coarse, pinky], pose[coarse, index], pose[coarse, thumb]
        )
    return out, seen.astype(np.float64), int(seen.sum()), int(coarse.sum())


def track_person(
    frames: Sequence[FrameLandmarks],
    frame_size: tuple[int, int],
    fps: float,
    *,
    max_gap_s: float = MAX_GAP_S,
    trim: bool = True,
    name: str = "video",
) -> TrackedPoses:
    """Keep one person in per-frame landmarks and turn them into gap-free PATS keypoints.

    Args:
        frames: the landmarks of each analysed frame.
        frame_size: ``(width, height)`` in pixels.
        fps: the analysis rate (frames per second of ``frames``).
        max_gap_s: longest body dropout filled by interpolation; a longer one is refused.
        trim: drop the frames before the person is first seen and after they are last seen
            (otherwise those count as gaps too).
        name: the video, for messages.

    Raises:
        PoseError: nobody in view; the person seen for under 1 s; a body dropout longer than
            ``max_gap_s`` (the stretch is named in seconds and frames).
    """
    if not (math.isfinite(max_gap_s) and max_gap_s >= 0):
        raise ConfigError(f"max_gap_s must be a non-negative number of seconds, got {max_gap_s}")
    boxes = [
        np.array([person_box(f.pose, f.visibility)]) if f.pose is not None else np.zeros((0, 3))
        for f in frames
    ]
    selection = select_person(boxes, frame_size, max_missing=max(1, round(fps)))
    body = selection.chosen >= 0
    for t in np.flatnonzero(body):  # a body whose shoulders coincide cannot be normalized
        pose = frames[t].pose
        if np.linalg.norm(pose[MP_LEFT_SHOULDER] - pose[MP_RIGHT_SHOULDER]) < 2.0:
            body[t] = False
    if not body.any():
        raise PoseError(
            f"nobody in view in {name}: no body was found in any of its {len(frames)} analysed "
            "frames; the speaker's upper body must be visible"
        )
    first, last = (int(np.flatnonzero(body)[0]), int(np.flatnonzero(body)[-1]) + 1)
    if not trim:
        first, last = 0, len(frames)
    kept = body[first:last]
    if (last - first) / fps < MIN_DURATION_S:
        raise PoseError(
            f"the speaker is in view for only {(last - first) / fps:.2f} s of {name}; a clip "
            f"needs at least {MIN_DURATION_S:g} s"
        )
    n = last - first
    pose = np.zeros((n, POSE_LANDMARKS, 2))
    vis = np.zeros((n, POSE_LANDMARKS))
    for t in np.flatnonzero(kept):
        pose[t], vis[t] = frames[first + t].pose, frames[first + t].visibility
    max_gap = int(math.floor(max_gap_s * fps + 1e-9))
    try:
        pose = fill_gaps(pose, kept, max_gap)
    except GapTooLong as gap:
        raise PoseError(
            f"the speaker is out of view in {name} from {_stretch(gap.start, gap.stop, fps, first)}"
            f", longer than the {max_gap_s:g} s gap that can be filled; cut the video there "
            "(or raise max_gap_s)"
        ) from None
    lefts: list[np.ndarray | None] = []
    rights: list[np.ndarray | None] = []
    for t in range(n):
        fr = frames[first + t]
        if kept[t]:
            left, right = assign_hands(fr.left_hand, fr.right_hand, fr.pose)
        else:
            left = right = None
        lefts.append(left)
        rights.append(right)
    lhand, lconf, lseen, lcoarse = _hand_track(
        lefts, pose, MP_LEFT_WRIST, MP_LEFT_PINKY, MP_LEFT_INDEX, MP_LEFT_THUMB, max_gap
    )
    rhand, rconf, rseen, rcoarse = _hand_track(
        rights, pose, MP_RIGHT_WRIST, MP_RIGHT_PINKY, MP_RIGHT_INDEX, MP_RIGHT_THUMB, max_gap
    )
    pixels, conf = pats_from_mediapipe(pose, vis, lhand, rhand, lconf, rconf)
    gaps = [stop - start for start, stop in runs(~kept)]
    stats = {
        "frames_with_body": int(body.sum()),
        "frames_with_left_hand": lseen,
        "frames_with_right_hand": rseen,
        "filled_body_frames": int((~kept).sum()),
        "longest_gap_frames": max(gaps, default=0),
        "hand_from_body_frames_left": lcoarse,
        "hand_from_body_frames_right": rcoarse,
        "people_tracks": selection.tracks,
        "other_detections": selection.other_detections,
    }
    return TrackedPoses(pixels, conf, first, stats)


@dataclass(frozen=True)
class VideoExtraction:
    """What :func:`extract_video` gets out of one video.

    Attributes:
        path: the video.
        poses: ``(T, 52, 2)`` float32 poses at 15 fps in the PATS ``pose/normalize`` convention.
        pixels: ``(T, 52, 2)`` float32 absolute keypoints in pixels of the video frame (for
            drawing over the video).
        confidence: ``(T, 52)`` float32 per-joint confidence in ``[0, 1]`` (0: interpolated or
            laid out, never seen).
        audio: ``(T_a, 64)`` float32 ``log_mel_400`` features of the same span.
        waveform: the span's audio, mono float32 at :data:`SAMPLE_RATE` (16 kHz).
        start_s: video time of pose frame 0, in seconds.
        canvas: ``(width, height)`` of the video frames.
        quality: the :class:`VideoQuality` report.
    """

    path: Path
    poses: np.ndarray
    pixels: np.ndarray
    confidence: np.ndarray
    audio: np.ndarray
    waveform: np.ndarray
    start_s: float
    canvas: tuple[int, int]
    quality: VideoQuality

    @property
    def sample_rate(self) -> int:
        return SAMPLE_RATE

    def clip(self, name: str | None = None) -> Clip:
        """The extraction as a :class:`Clip` (checks that audio and poses agree)."""
        return Clip(self.audio, self.poses, name=name or self.path.stem)

    def save(self, folder: str | Path, name: str | None = None) -> tuple[Path, Path]:
        """Write ``<name>.wav`` and ``<name>.npz`` (the speaker-folder format) into ``folder``.

        The ``.npz`` holds ``poses`` and ``fps`` (what :func:`load_speaker_dir` reads) and also
        ``confidence``, ``pixels``, ``canvas``, ``start_s`` and ``quality`` (JSON), which
        ``render --over-video`` uses. Each file is written atomically.
        """
        from personalize.export import write_speaker_clip

        return write_speaker_clip(
            folder,
            name or self.path.stem,
            self.poses,
            self.waveform,
            SAMPLE_RATE,
            extra={
                "confidence": self.confidence,
                "pixels": self.pixels,
                "canvas": np.asarray(self.canvas, dtype=np.int64),
                "start_s": np.float64(self.start_s),
                "quality": np.str_(json.dumps(self.quality.model_dump())),
            },
        )


def default_stride(video_fps: float, target_fps: float = FPS) -> int:
    """The largest frame stride that keeps the analysed rate at or above ``target_fps``."""
    return max(1, int(math.floor(video_fps / target_fps + 1e-6)))


def _audio_span(wave: np.ndarray, offset: float, start_s: float, seconds: float) -> np.ndarray:
    """``seconds`` of audio from video time ``start_s`` (zero-padded past the track's end)."""
    a0 = int(round((start_s - offset) * SAMPLE_RATE))
    n = int(round(seconds * SAMPLE_RATE))
    out = np.zeros(n, dtype=np.float32)
    src0, dst0 = max(a0, 0), max(-a0, 0)
    take = max(0, min(n - dst0, len(wave) - src0))
    out[dst0 : dst0 + take] = wave[src0 : src0 + take]
    return out


def extract_video(
    path: str | Path,
    *,
    max_gap_s: float = MAX_GAP_S,
    stride: int | None = None,
    max_seconds: float | None = None,
    trim: bool = True,
    landmarker: str = "holistic",
    progress: Callable[[int, int], None] | None = None,
) -> VideoExtraction:
    """Extract one speaker's poses, per-joint confidences and audio features from a video.

    Args:
        path: the video file (anything FFmpeg reads: MP4, MOV, MKV, WebM, AVI) with an audio
            track.
        max_gap_s: longest dropout of the body filled by interpolation (default 0.5 s); a
            longer one is an error naming the stretch.
        stride: analyse every ``stride``-th frame; default: the largest that keeps 15 fps or
            more (3 at 50 fps, 2 at 30 fps, 1 at 25 fps).
        max_seconds: analyse only the first ``max_seconds`` of the video.
        trim: cut the stretches before the person is first seen and after they are last seen.
        landmarker: ``"holistic"`` (body and hands, default) or ``"pose"`` (the body alone,
            without the hand and face models; hands laid out from the pose model, no finger
            motion).
        progress: called as ``progress(analysed, expected)`` after each analysed frame.

    Returns:
        the :class:`VideoExtraction`.

    Raises:
        VideoDependencyError: PyAV or MediaPipe is missing (says what to install).
        DataError: a missing, unreadable or truncated file, or one without a video stream.
        AudioError: no audio track, or a silent one.
        PoseError: nobody in view, or a dropout too long to fill (the stretch is named).
    """
    p = Path(path)
    if landmarker not in LANDMARKERS:
        raise ConfigError(f"landmarker must be one of {', '.join(LANDMARKERS)}, got {landmarker!r}")
    info = decode.probe(p)
    wave, audio_offset = decode.read_audio(info, SAMPLE_RATE)  # no audio: refuse before the work
    if stride is None:
        stride = default_stride(info.fps)
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ConfigError(f"stride must be a positive whole number, got {stride!r}")
    afps = info.fps / stride
    expected = math.ceil((info.frames or round(info.duration * info.fps)) / stride)
    if max_seconds is not None:
        expected = min(expected, math.ceil(max_seconds * afps))
    frames: list[FrameLandmarks] = []
    with LANDMARKERS[landmarker]() as model:
        for time, rgb in decode.iter_frames(info, stride):
            if max_seconds is not None and time >= max_seconds:
                break
            frames.append(model(rgb))
            if progress is not None:
                progress(len(frames), expected)
    if not frames:
        raise DataError(f"video {str(p)!r} has no frames")
    tracked = track_person(frames, (info.width, info.height), afps, max_gap_s=max_gap_s,
                           trim=trim, name=repr(str(p)))  # fmt: skip
    shoulder = np.linalg.norm(tracked.pixels[:, RSHOULDER] - tracked.pixels[:, 0], axis=-1)
    if np.any(shoulder < 1e-3):  # cannot happen after track_person's check; keep it explicit
        raise PoseError(f"{str(p)!r}: a frame has the right shoulder on the neck")
    normalized = normalize(tracked.pixels)
    poses = resample_poses(normalized, afps)
    pixels = resample_poses(tracked.pixels.astype(np.float32), afps)
    conf2 = np.repeat(tracked.confidence[..., None], 2, axis=-1).astype(np.float32)
    confidence = np.clip(resample_poses(conf2, afps)[..., 0], 0.0, 1.0)
    start_s = tracked.first / afps
    seconds = len(poses) / FPS
    span = _audio_span(wave, audio_offset, start_s, seconds)
    features = audio_features(span, SAMPLE_RATE)
    n_kept = len(tracked.pixels)
    stats = tracked.stats
    quality = VideoQuality(
        video=str(p),
        width=info.width,
        height=info.height,
        video_fps=info.fps,
        analysis_fps=afps,
        analysed_frames=len(frames),
        pose_frames=len(poses),
        start_s=start_s,
        end_s=start_s + n_kept / afps,
        longest_gap_s=stats["longest_gap_frames"] / afps,
        mean_confidence=float(confidence.mean()),
        mean_body_confidence=float(confidence[:, :10].mean()),
        **stats,
    )
    return VideoExtraction(
        path=p,
        poses=poses,
        pixels=pixels,
        confidence=confidence.astype(np.float32),
        audio=features,
        waveform=span,
        start_s=start_s,
        canvas=(info.width, info.height),
        quality=quality,
    )


def load_video(
    path: str | Path | Sequence[str | Path],
    speaker: str | None = None,
    **options: object,
) -> Experience:
    """Read one or more videos of a speaker as an :class:`Experience` (one clip per video).

    Args:
        path: a video file, or a list of them.
        speaker: the speaker's name; default: the first video's file name without suffix.
        **options: passed to :func:`extract_video` (``max_gap_s``, ``stride``, ``max_seconds``,
            ``trim``, ``landmarker``).

    Raises:
        the errors of :func:`extract_video`; nothing is written.
    """
    paths = [Path(path)] if isinstance(path, (str, Path)) else [Path(p) for p in path]
    if not paths:
        raise DataError("load_video needs at least one video file")
    extractions = [extract_video(p, **options) for p in paths]  # type: ignore[arg-type]
    name = speaker or paths[0].stem
    return Experience(name, tuple(e.clip() for e in extractions),
                      source=", ".join(str(p) for p in paths))  # fmt: skip
