"""The extracted skeleton drawn over the video it came from (``render POSES --over-video``).

So that a user can check an extraction with their own eyes: each pose frame (15 fps) is drawn
in OpenPose colours (:func:`personalize.export.draw_skeleton`) on the video frame shown at that
moment, and the frames go to an MP4 (H.264 through PyAV), a GIF, or a folder of PNG frames.

The poses come from ``personalize extract``'s ``.npz``: it keeps the absolute ``pixels`` and the
video time of its first frame (``start_s``) beside the normalized ``poses``. Poses without
pixels (generated ones) are placed in the middle of the frame at a fitted scale.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from personalize.data.poses import FPS
from personalize.errors import ConfigError, DataError
from personalize.export import canvas_keypoints, draw_skeleton, openpose_frames

__all__ = ["OVER_VIDEO_FORMATS", "read_extraction_file", "render_over_video"]

OVER_VIDEO_FORMATS = (".mp4", ".gif", "")
"""What ``out`` may be: an ``.mp4`` or ``.gif`` file, or a folder (no suffix) of PNG frames."""


def read_extraction_file(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a pose ``.npz`` (``poses`` and, when extracted from video, ``pixels``,
    ``confidence``, ``start_s``, ``canvas``), read without unpickling."""
    from personalize.data.speaker_dir import load_poses_file

    p = Path(path)
    poses = load_poses_file(p)  # checks shape, finiteness, fps; resamples to 15 fps
    out: dict[str, np.ndarray] = {"poses": poses}
    if p.suffix.lower() == ".npz":
        with np.load(p, allow_pickle=False) as z:
            for key in ("pixels", "confidence", "start_s", "canvas"):
                if key in z.files:
                    out[key] = np.asarray(z[key])
    if "pixels" in out and out["pixels"].shape != poses.shape:
        out.pop("pixels")  # stored at another rate than the poses: not usable as is
        out.pop("confidence", None)
    return out


def _frames_at(video: Path, times: np.ndarray):
    """Yield the RGB video frame shown at each of ``times`` (seconds, increasing)."""
    from personalize.data.video import decode

    info = decode.probe(video)
    k = 0
    shown: np.ndarray | None = None
    for time, rgb in decode.iter_frames(info, 1):
        if shown is None:
            shown = rgb
        while k < len(times) and times[k] < time - 0.5 / info.fps:
            yield shown
            k += 1
        if k >= len(times):
            return
        shown = rgb
    while shown is not None and k < len(times):
        yield shown
        k += 1


def render_over_video(
    poses_file: str | Path,
    video: str | Path,
    out: str | Path,
    *,
    max_side: int | None = 640,
    overwrite: bool = False,
) -> Path:
    """Draw the poses of ``poses_file`` over the frames of ``video`` into ``out``.

    Args:
        poses_file: a pose ``.npz`` (from ``personalize extract``: drawn at its own pixels and
            times) or ``.npy``.
        video: the video the poses came from.
        out: ``.mp4``, ``.gif``, or a folder for PNG frames.
        max_side: scale frames down so the longer side is at most this many pixels (None:
            full size).
        overwrite: replace an existing ``out``.

    Returns:
        ``out``.

    Raises:
        ConfigError: an ``out`` of another type, or one that exists without ``overwrite``.
        DataError, PoseError: bad pose file or video (see :func:`read_extraction_file`).
    """
    from personalize.export import _require_pil

    Image, _ = _require_pil()
    target = Path(out)
    if target.suffix.lower() not in OVER_VIDEO_FORMATS:
        raise ConfigError(f"out must be an .mp4 or .gif file or a folder, got {str(target)!r}")
    if target.exists() and not overwrite:
        raise ConfigError(f"{str(target)!r} exists; pass overwrite=True to replace it")
    data = read_extraction_file(poses_file)
    from personalize.data.video import decode

    info = decode.probe(video)
    poses = data["poses"]
    start = float(data.get("start_s", 0.0))
    if "pixels" in data:
        pixels = data["pixels"].astype(np.float64)
        conf = data.get("confidence")
        canvas = tuple(int(v) for v in data.get("canvas", (info.width, info.height)))
        if canvas != (info.width, info.height):
            raise DataError(
                f"{str(poses_file)!r} was extracted from a {canvas[0]}x{canvas[1]} video, but "
                f"{str(video)!r} is {info.width}x{info.height}; is it the same video?"
            )
    else:
        pixels, _ = canvas_keypoints(poses, (info.width, info.height))
        conf = None
    body, left, right = openpose_frames(pixels, conf)
    factor = 1.0
    if max_side is not None and max(info.width, info.height) > max_side:
        factor = max_side / max(info.width, info.height)
    size = tuple(max(2, round(side * factor)) // 2 * 2 for side in (info.width, info.height))
    for arr in (body, left, right):
        arr[..., :2] *= (size[0] / info.width, size[1] / info.height)
    times = start + np.arange(len(poses)) / FPS
    images = []
    for t, rgb in enumerate(_frames_at(Path(video), times)):
        image = Image.fromarray(rgb).convert("RGB")
        if image.size != size:
            image = image.resize(size, Image.BILINEAR)
        images.append(draw_skeleton(image, body[t], left[t], right[t], min_confidence=0.0))
    if not images:
        raise DataError(f"{str(video)!r} has no frames at the poses' times (from {start:.2f} s)")
    _write(images, target)
    return target


def _write(images: list[Any], target: Path) -> None:
    from personalize.storage import atomic_directory, atomic_write

    suffix = target.suffix.lower()
    if suffix == "":
        with atomic_directory(target, replace=True) as tmp:
            for t, image in enumerate(images):
                image.save(tmp / f"frame_{t:06d}.png", format="PNG")
        return
    buffer = io.BytesIO()
    if suffix == ".gif":
        images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:],
                       duration=round(1000 / FPS), loop=0)  # fmt: skip
    else:
        _encode_mp4(images, buffer)
    atomic_write(target, buffer.getvalue())


def _encode_mp4(images: list[Any], buffer: io.BytesIO) -> None:
    from fractions import Fraction

    from personalize.data.video.decode import require_av

    av = require_av()
    codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
    with av.open(buffer, mode="w", format="mp4") as container:
        stream = container.add_stream(codec, rate=Fraction(FPS))
        stream.width, stream.height = images[0].size
        stream.pix_fmt = "yuv420p"
        for image in images:
            frame = av.VideoFrame.from_ndarray(np.asarray(image), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)
