"""Gestures out in the formats pose-driven tools read (issue 12).

- :func:`write_openpose_json`: one OpenPose-style JSON file per frame (BODY_25 body and both
  21-point hands, ``x, y, confidence`` in pixels of a stated canvas), what OpenPose's
  ``--write_json`` writes and :func:`personalize.data.openpose.load_openpose` reads back;
- :func:`write_pose_images`: OpenPose-colour skeletons on black, one PNG per frame (the
  conditioning images pose-guided image and video models read); :func:`draw_skeleton` draws
  the same skeleton on any image (``render --over-video`` uses it);
- :func:`write_speaker_clip`: ``<name>.wav`` + ``<name>.npz``, one clip of the speaker-folder
  format;
- :func:`write_poses`: one entry point for ``generate --format npz|openpose-json|pose-images``.

PATS poses have no pixels: joint 0 is the neck (absolute, or 0 for generated poses) and every
other joint is relative to it in units where the shoulder is 167 long. :func:`canvas_keypoints`
places them on a canvas: one scale for the whole sequence (the skeleton's size does not pulse
from frame to frame) and a fixed neck position, chosen so every frame fits.
BODY_25 points PATS does not have (hips, legs, ears, feet) are written as ``0, 0, 0``, the way
OpenPose writes an undetected point.
"""

from __future__ import annotations

import colorsys
import io
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from personalize.data.openpose import BODY_MAPS, HAND_POINTS, LEFT_HAND_JOINTS, RIGHT_HAND_JOINTS
from personalize.data.poses import FPS, NUM_JOINTS, as_joints, check_finite
from personalize.errors import ConfigError, DataError, PoseError
from personalize.storage import atomic_directory, atomic_write

__all__ = [
    "FORMATS",
    "CanvasMapping",
    "canvas_keypoints",
    "draw_skeleton",
    "openpose_frames",
    "write_openpose_json",
    "write_pose_images",
    "write_poses",
    "write_speaker_clip",
]

FORMATS = ("npz", "openpose-json", "pose-images")
"""The ``--format`` values of ``personalize generate``."""

DEFAULT_CANVAS = (512, 512)

_BODY25_FROM_PATS = {body: joint for joint, body in BODY_MAPS[25].items()}

# OpenPose's colour convention for the body: one hue per limb, red at the right shoulder going
# round the wheel; keypoints in the hue of their index. (Only the limbs PATS joints make.)
_BODY_LIMBS: tuple[tuple[int, int, tuple[int, int, int]], ...] = (
    (1, 2, (255, 0, 0)),  # neck - right shoulder
    (1, 5, (255, 85, 0)),  # neck - left shoulder
    (2, 3, (255, 170, 0)),  # right upper arm
    (3, 4, (255, 255, 0)),  # right forearm
    (5, 6, (170, 255, 0)),  # left upper arm
    (6, 7, (85, 255, 0)),  # left forearm
    (1, 0, (0, 0, 255)),  # neck - nose
    (0, 15, (85, 0, 255)),  # nose - right eye
    (0, 16, (255, 0, 255)),  # nose - left eye
)
_POINT_COLOURS = {0: (255, 0, 0), 1: (255, 85, 0), 2: (255, 170, 0), 3: (255, 255, 0),
                  4: (170, 255, 0), 5: (85, 255, 0), 6: (0, 255, 0), 7: (0, 255, 85),
                  15: (255, 0, 170), 16: (170, 0, 255)}  # fmt: skip
_LIMB_ALPHA = 0.6  # limbs are drawn at 60 % over the background, points at full strength
_HAND_EDGES = tuple((0 if k % 4 == 0 else k, k + 1) for k in range(20))
_HAND_EDGE_COLOURS = tuple(
    tuple(int(255 * c) for c in colorsys.hsv_to_rgb(i / len(_HAND_EDGES), 1.0, 1.0))
    for i in range(len(_HAND_EDGES))
)
_HAND_POINT_COLOUR = (0, 0, 255)


# ----------------------------------------------------------------------------- placement


@dataclass(frozen=True)
class CanvasMapping:
    """How PATS pose units map to canvas pixels: ``pixel = neck + scale * (joint - neck)``.

    Attributes:
        canvas: ``(width, height)`` in pixels.
        scale: pixels per pose unit (the shoulder, 167 units, is ``167 * scale`` pixels).
        neck: ``(x, y)`` pixel position of the neck in every frame.
    """

    canvas: tuple[int, int]
    scale: float
    neck: tuple[float, float]


def _check_canvas(canvas: tuple[int, int]) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in canvas)
    except (TypeError, ValueError):
        raise ConfigError(f"canvas must be (width, height) in pixels, got {canvas!r}") from None
    if w < 16 or h < 16 or w > 8192 or h > 8192:
        raise ConfigError(f"canvas must be between 16 and 8192 pixels a side, got {w}x{h}")
    return w, h


def _poses(poses: Any) -> np.ndarray:
    joints = as_joints(poses)
    if joints.ndim != 3 or len(joints) == 0:
        raise PoseError(f"poses have shape {np.shape(poses)}; expected (T, 52, 2) with T >= 1")
    check_finite(joints)
    return joints.astype(np.float64)


def canvas_keypoints(
    poses: Any,
    canvas: tuple[int, int] = DEFAULT_CANVAS,
    *,
    scale: float | None = None,
    margin: float = 0.08,
) -> tuple[np.ndarray, CanvasMapping]:
    """Place PATS poses on a canvas: ``(T, 52, 2)`` pixel positions and the mapping used.

    Args:
        poses: ``(T, 52, 2)`` or ``(T, 104)`` PATS poses (the neck's absolute value is ignored).
        canvas: ``(width, height)`` in pixels.
        scale: pixels per pose unit; default: the largest that fits every frame inside the
            canvas less ``margin`` on each side.
        margin: fraction of the canvas kept free on each side when fitting.
    """
    w, h = _check_canvas(canvas)
    rel = _poses(poses)
    rel[:, 0] = 0.0  # PATS: every other joint is already relative to the neck
    lo, hi = rel.reshape(-1, 2).min(0), rel.reshape(-1, 2).max(0)
    if scale is None:
        span = np.maximum(hi - lo, 1e-6)
        scale = float(min(w * (1 - 2 * margin) / span[0], h * (1 - 2 * margin) / span[1]))
    elif not (np.isfinite(scale) and scale > 0):
        raise ConfigError(f"scale must be a positive number of pixels per unit, got {scale}")
    neck = (w / 2 - scale * (lo[0] + hi[0]) / 2, h / 2 - scale * (lo[1] + hi[1]) / 2)
    pixels = np.asarray(neck) + scale * rel
    return pixels, CanvasMapping((w, h), float(scale), (float(neck[0]), float(neck[1])))


def openpose_frames(
    pixels: np.ndarray, confidence: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(T, 52, 2)`` pixel keypoints → BODY_25 ``(T, 25, 3)`` and hands ``(T, 21, 3)`` x2.

    Args:
        pixels: PATS keypoints in pixels.
        confidence: ``(T, 52)`` per-joint confidence; 1 everywhere when omitted.
    """
    px = np.asarray(pixels, dtype=np.float64)
    n = len(px)
    conf = np.ones((n, NUM_JOINTS)) if confidence is None else np.asarray(confidence, np.float64)
    if conf.shape != (n, NUM_JOINTS):
        raise PoseError(f"confidence has shape {conf.shape}; expected ({n}, {NUM_JOINTS})")
    body = np.zeros((n, 25, 3))
    for k, joint in _BODY25_FROM_PATS.items():
        body[:, k, :2], body[:, k, 2] = px[:, joint], conf[:, joint]
    hands = []
    for idx in (LEFT_HAND_JOINTS, RIGHT_HAND_JOINTS):
        hand = np.zeros((n, HAND_POINTS, 3))
        hand[..., :2], hand[..., 2] = px[:, list(idx)], conf[:, list(idx)]
        hands.append(hand)
    return body, hands[0], hands[1]


def _round(values: np.ndarray) -> list[float]:
    return [round(float(v), 3) for v in values.ravel()]


def _prepare_folder(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError(f"{str(out_dir)!r} exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise DataError(f"folder {str(out_dir)!r} is not empty; pass overwrite=True to replace it")


def write_openpose_json(
    poses: Any,
    out_dir: str | Path,
    *,
    canvas: tuple[int, int] = DEFAULT_CANVAS,
    pixels: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    scale: float | None = None,
    prefix: str = "frame",
    overwrite: bool = False,
) -> list[Path]:
    """Write poses as OpenPose JSON, one ``<prefix>_<000000>_keypoints.json`` per frame.

    Each file holds one person: ``pose_keypoints_2d`` (BODY_25, 75 numbers),
    ``hand_left_keypoints_2d`` and ``hand_right_keypoints_2d`` (63 each), empty face and 3D
    lists, as OpenPose 1.3+ writes them, plus a ``personalize`` entry with the canvas size, the
    frame rate and the pixels-per-unit scale (readers ignore keys they do not know). The
    folder is written whole or not at all.

    Args:
        poses: ``(T, 52, 2)`` PATS poses.
        out_dir: the folder to create.
        canvas: ``(width, height)`` of the pixel coordinates.
        pixels: ``(T, 52, 2)`` absolute pixel keypoints to write instead of placing ``poses``
            on the canvas (e.g. an extraction's own pixels, with the video's size as canvas).
        confidence: ``(T, 52)`` per-joint confidence; 1 when omitted.
        scale: pixels per pose unit (default: fit the canvas, see :func:`canvas_keypoints`).
        prefix: file name prefix.
        overwrite: replace a non-empty ``out_dir``.

    Returns:
        the files written, in frame order.
    """
    out = Path(out_dir)
    _prepare_folder(out, overwrite)
    if pixels is None:
        px, mapping = canvas_keypoints(poses, canvas, scale=scale)
        meta = {"canvas": list(mapping.canvas), "scale": mapping.scale, "fps": FPS}
    else:
        px = _poses(pixels)
        meta = {"canvas": list(_check_canvas(canvas)), "fps": FPS}
    body, left, right = openpose_frames(px, confidence)
    names = [f"{prefix}_{t:06d}_keypoints.json" for t in range(len(px))]
    with atomic_directory(out, replace=True) as tmp:
        for t, name in enumerate(names):
            doc = {
                "version": 1.3,
                "people": [{
                    "person_id": [-1],
                    "pose_keypoints_2d": _round(body[t]),
                    "face_keypoints_2d": [],
                    "hand_left_keypoints_2d": _round(left[t]),
                    "hand_right_keypoints_2d": _round(right[t]),
                    "pose_keypoints_3d": [],
                    "face_keypoints_3d": [],
                    "hand_left_keypoints_3d": [],
                    "hand_right_keypoints_3d": [],
                }],
                "personalize": {**meta, "frame": t},
            }  # fmt: skip
            (tmp / name).write_text(json.dumps(doc), encoding="utf-8")
    return [out / name for name in names]


# ----------------------------------------------------------------------------- drawing


def _require_pil() -> Any:
    try:
        from PIL import Image, ImageDraw
    except ImportError as err:
        from personalize.render import RenderDependencyError

        raise RenderDependencyError(
            f"drawing pose images needs Pillow ({err}); install it with: "
            'pip install "personalize[render]"'
        ) from None
    return Image, ImageDraw


def draw_skeleton(
    image: Any,
    body: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    *,
    min_confidence: float = 0.0,
    stick: int | None = None,
) -> Any:
    """Draw one frame's OpenPose-colour skeleton onto a PIL image (in place) and return it.

    Args:
        image: a PIL RGB image.
        body: ``(25, 3)`` BODY_25 ``x, y, confidence``; points with confidence 0 (or below
            ``min_confidence``) are not drawn.
        left, right: ``(21, 3)`` hand points.
        stick: limb width in pixels; default scales with the image (4 px at 512).
    """
    _, ImageDraw = _require_pil()
    draw = ImageDraw.Draw(image)
    side = min(image.size)
    stick = stick or max(2, round(side / 128))
    dot = max(2, round(stick * 1.1))

    def ok(p: np.ndarray) -> bool:
        return bool(p[2] > 0 and p[2] >= min_confidence and np.all(np.isfinite(p[:2])))

    for a, b, colour in _BODY_LIMBS:
        if ok(body[a]) and ok(body[b]):
            dim = tuple(int(c * _LIMB_ALPHA) for c in colour)
            draw.line([tuple(body[a, :2]), tuple(body[b, :2])], fill=dim, width=stick)
    for k, colour in _POINT_COLOURS.items():
        if ok(body[k]):
            x, y = body[k, :2]
            draw.ellipse([x - dot, y - dot, x + dot, y + dot], fill=colour)
    hand_stick = max(1, stick // 2)
    for hand in (left, right):
        for (a, b), colour in zip(_HAND_EDGES, _HAND_EDGE_COLOURS, strict=True):
            if ok(hand[a]) and ok(hand[b]):
                draw.line([tuple(hand[a, :2]), tuple(hand[b, :2])], fill=colour, width=hand_stick)
        for p in hand:
            if ok(p):
                r = max(1, dot // 2)
                draw.ellipse([p[0] - r, p[1] - r, p[0] + r, p[1] + r], fill=_HAND_POINT_COLOUR)
    return image


def write_pose_images(
    poses: Any,
    out_dir: str | Path,
    *,
    canvas: tuple[int, int] = DEFAULT_CANVAS,
    pixels: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    scale: float | None = None,
    prefix: str = "frame",
    overwrite: bool = False,
) -> list[Path]:
    """Write OpenPose-colour skeletons on black, one ``<prefix>_<000000>.png`` per frame.

    Same placement and arguments as :func:`write_openpose_json`; the folder is written whole
    or not at all. Needs Pillow (the ``render`` extra).
    """
    Image, _ = _require_pil()
    out = Path(out_dir)
    _prepare_folder(out, overwrite)
    size = _check_canvas(canvas)
    px = canvas_keypoints(poses, size, scale=scale)[0] if pixels is None else _poses(pixels)
    body, left, right = openpose_frames(px, confidence)
    names = [f"{prefix}_{t:06d}.png" for t in range(len(px))]
    with atomic_directory(out, replace=True) as tmp:
        for t, name in enumerate(names):
            image = Image.new("RGB", size, (0, 0, 0))
            draw_skeleton(image, body[t], left[t], right[t])
            image.save(tmp / name, format="PNG")
    return [out / name for name in names]


# ----------------------------------------------------------------------------- files


def write_speaker_clip(
    folder: str | Path,
    name: str,
    poses: Any,
    waveform: np.ndarray,
    sample_rate: int,
    *,
    fps: float = FPS,
    extra: Mapping[str, np.ndarray] | None = None,
) -> tuple[Path, Path]:
    """Write one clip of the speaker-folder format: ``<name>.wav`` and ``<name>.npz``.

    ``personalize.data.load_speaker_dir`` pairs the two by their stem. The ``.npz`` holds
    ``poses`` ((T, 52, 2) float32) and ``fps``, plus any ``extra`` arrays (never objects:
    the loader reads with ``allow_pickle=False``). Both files are written atomically; the
    ``.npz`` last, so a folder never holds poses without their audio.

    Returns:
        the ``.wav`` and ``.npz`` paths.
    """
    import soundfile as sf

    if not name or Path(name).name != name or name.startswith("."):
        raise DataError(f"clip name {name!r} must be a plain file name")
    joints = _poses(poses).astype(np.float32)
    arrays: dict[str, np.ndarray] = {"poses": joints, "fps": np.asarray(fps)}
    for key, value in (extra or {}).items():
        arr = np.asarray(value)
        if arr.dtype == object or key in arrays:
            raise DataError(f"extra array {key!r} is an object array or a reserved key")
        arrays[key] = arr
    wave = np.asarray(waveform, dtype=np.float32).reshape(-1)
    wav_bytes = io.BytesIO()
    sf.write(wav_bytes, wave, int(sample_rate), format="WAV", subtype="PCM_16")
    npz_bytes = io.BytesIO()
    np.savez(npz_bytes, **arrays)
    folder = Path(folder)
    wav_path, npz_path = folder / f"{name}.wav", folder / f"{name}.npz"
    atomic_write(wav_path, wav_bytes.getvalue())
    atomic_write(npz_path, npz_bytes.getvalue())
    return wav_path, npz_path


def write_poses(
    poses: Any,
    out: str | Path,
    fmt: str = "npz",
    *,
    speaker: str | None = None,
    canvas: tuple[int, int] = DEFAULT_CANVAS,
    overwrite: bool = False,
) -> Path:
    """Write generated poses in one of :data:`FORMATS` (``personalize generate --format``).

    ``npz``: one file (``out`` must end in ``.npz``), via
    :func:`personalize.data.poses.save_poses_file`; ``openpose-json`` and ``pose-images``: a
    folder ``out`` of per-frame files on a ``canvas``-sized canvas.
    """
    if fmt not in FORMATS:
        raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out = Path(out)
    if fmt == "npz":
        from personalize.data.poses import save_poses_file

        return save_poses_file(out, poses, FPS, speaker=speaker)
    if out.suffix:
        raise ConfigError(
            f"--format {fmt} writes a folder of frames; {str(out)!r} looks like a file"
        )
    writer = write_openpose_json if fmt == "openpose-json" else write_pose_images
    writer(poses, out, canvas=canvas, overwrite=overwrite)
    return out
