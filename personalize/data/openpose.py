"""OpenPose JSON frames → the 52-joint PATS layout (SPEC 2.1).

OpenPose writes one JSON file per video frame. Each holds ``people``, a list of detections, and
this module reads ``people[0]``: ``pose_keypoints_2d`` (BODY_25, 25 × ``x, y, confidence``; the
older COCO-18 body with 18 points is accepted too) and ``hand_left_keypoints_2d`` /
``hand_right_keypoints_2d`` (21 points each: wrist, then thumb, index, middle, ring and little
finger, four points each, base to tip).

Mapping onto the PATS joints (SPEC 2.1): Neck ← body 1, RShoulder/RElbow/RWrist ← 2/3/4,
LShoulder/LElbow/LWrist ← 5/6/7, Nose ← 0, REye/LEye ← 15/16 (COCO: 14/15), LHandRoot and the
20 left-hand joints ← left hand 0..20, RHandRoot and the 20 right-hand joints ← right hand 0..20.

Missing data is never turned into zeros. A keypoint whose confidence is below ``min_confidence``
(OpenPose writes ``0, 0, 0`` for an undetected point), a missing hand, and a frame with no person
are all gaps, filled per joint by linear interpolation in time between the nearest confident
frames; gaps at the start or end take the nearest confident value. A joint with no confident
observation in the whole sequence is an error, as is a sequence with no person at all.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from personalize.data.poses import JOINT_NAMES, NUM_JOINTS
from personalize.data.poses import normalize as pats_normalize
from personalize.errors import ConfigError, DataError, PoseError

_BODY25 = {0: 1, 1: 2, 2: 3, 3: 4, 4: 5, 5: 6, 6: 7, 7: 0, 8: 15, 9: 16}
_COCO18 = {0: 1, 1: 2, 2: 3, 3: 4, 4: 5, 5: 6, 6: 7, 7: 0, 8: 14, 9: 15}
BODY_MAPS = {25: _BODY25, 18: _COCO18}
"""PATS joint index → OpenPose body keypoint index, per body model (by point count)."""

LEFT_HAND_JOINTS = range(10, 31)
"""PATS joints filled from ``hand_left_keypoints_2d`` points 0..20 (LHandRoot first)."""

RIGHT_HAND_JOINTS = range(31, 52)
"""PATS joints filled from ``hand_right_keypoints_2d`` points 0..20 (RHandRoot first)."""

HAND_POINTS = 21


MAX_FRAME_BYTES = 4 * 2**20
"""Largest OpenPose frame file read (4 MiB; a real frame with many people is a few tens of kB)."""


def _frame_key(path: Path) -> tuple:
    # Natural sort, so that frame_10 follows frame_9 even without zero padding.
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", path.name))


def openpose_files(path: str | Path) -> list[Path]:
    """The JSON frame files of an OpenPose folder in frame order, or ``[path]`` for one file.

    Raises:
        DataError: if the path does not exist or a folder holds no ``.json`` file.
    """
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise DataError(f"OpenPose path {str(p)!r} does not exist; pass a folder of JSON frames")
    files = sorted((f for f in p.iterdir() if f.suffix.lower() == ".json" and f.is_file()),
                   key=_frame_key)  # fmt: skip
    if not files:
        raise DataError(
            f"OpenPose folder {str(p)!r} holds no .json files; write them with OpenPose's "
            "--write_json option"
        )
    return files


def _points(person: dict, key: str, count: int | tuple[int, ...], file: Path) -> np.ndarray | None:
    values = person.get(key)
    if values is None:
        return None
    if not isinstance(values, list):
        raise PoseError(
            f"OpenPose file {str(file)!r}: {key} is {type(values).__name__}, not a list of numbers"
        )
    if not values:
        return None
    counts = (count,) if isinstance(count, int) else count
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise PoseError(f"OpenPose file {str(file)!r}: {key} is not a list of numbers") from None
    if arr.ndim != 1 or arr.size not in tuple(3 * c for c in counts):
        raise PoseError(
            f"OpenPose file {str(file)!r}: {key} has {arr.size} values; expected "
            f"{' or '.join(str(3 * c) for c in counts)} (x, y, confidence per point)"
        )
    return arr.reshape(-1, 3)


def _read_frame(file: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Absolute ``(52, 2)`` keypoints and ``(52,)`` confidences of one file; None: no person."""
    try:
        size = file.stat().st_size
        if size > MAX_FRAME_BYTES:
            raise PoseError(
                f"OpenPose file {str(file)!r} is {size} bytes; one frame's JSON is at most "
                f"{MAX_FRAME_BYTES} bytes"
            )
        doc = json.loads(file.read_text(encoding="utf-8"))
    except RecursionError:
        raise PoseError(
            f"OpenPose file {str(file)!r} is JSON nested too deeply to be a frame"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PoseError(
            f"OpenPose file {str(file)!r} is not valid JSON ({err}); re-export or delete it"
        ) from None
    people = doc.get("people") if isinstance(doc, dict) else None
    if not isinstance(people, list):
        raise PoseError(
            f"OpenPose file {str(file)!r} has no 'people' list; is it an OpenPose --write_json "
            "output?"
        )
    if not people:
        return None
    person = people[0]
    if not isinstance(person, dict):
        raise PoseError(f"OpenPose file {str(file)!r}: people[0] is not an object")
    xy = np.zeros((NUM_JOINTS, 2))
    conf = np.zeros(NUM_JOINTS)
    body = _points(person, "pose_keypoints_2d", tuple(BODY_MAPS), file)
    if body is not None:
        for joint, k in BODY_MAPS[len(body)].items():
            xy[joint], conf[joint] = body[k, :2], body[k, 2]
    for key, joints in (
        ("hand_left_keypoints_2d", LEFT_HAND_JOINTS),
        ("hand_right_keypoints_2d", RIGHT_HAND_JOINTS),
    ):
        hand = _points(person, key, HAND_POINTS, file)
        if hand is not None:
            xy[list(joints)], conf[list(joints)] = hand[:, :2], hand[:, 2]
    return xy, conf


def load_openpose(
    path: str | Path, *, min_confidence: float = 0.1, normalize: bool = True
) -> np.ndarray:
    """Read OpenPose JSON frames as ``(T, 52, 2)`` poses in the PATS layout.

    Args:
        path: a folder of per-frame JSON files (sorted by name, numbers compared as numbers),
            or a single JSON file (one frame).
        min_confidence: keypoints below this confidence are gaps, filled by interpolation
            over time (default 0.1; must be in ``[0, 1)``).
        normalize: apply the PATS ``pose/normalize`` convention (default True); False returns
            absolute image coordinates in pixels.

    Returns:
        ``(T, 52, 2)`` float32 poses, one frame per file, at the video's frame rate (PATS data
        is 15 fps; resample other rates before pairing with audio).

    Raises:
        DataError: the path does not exist or the folder holds no JSON file.
        PoseError: a corrupt JSON file or bad keypoint list (the file is named); no person in
            any frame (or in a single-file input); a joint with no confident observation in the
            whole sequence (the joint and folder are named).
        ConfigError: ``min_confidence`` outside ``[0, 1)``.
    """
    if not 0.0 <= float(min_confidence) < 1.0:
        raise ConfigError(f"min_confidence must be in [0, 1), got {min_confidence}")
    files = openpose_files(path)
    frames = [_read_frame(f) for f in files]
    if all(fr is None for fr in frames):
        what = f"file {str(files[0])!r}" if len(files) == 1 else f"folder {str(path)!r}"
        raise PoseError(
            f"OpenPose {what} has no person in any of its {len(files)} frame(s) (empty "
            "'people'); check the video or the OpenPose detection threshold"
        )
    xy = np.zeros((len(files), NUM_JOINTS, 2))
    seen = np.zeros((len(files), NUM_JOINTS), dtype=bool)
    for t, fr in enumerate(frames):
        if fr is not None:
            xy[t], seen[t] = fr[0], (fr[1] >= min_confidence) & (fr[1] > 0)
    seen &= np.all(np.isfinite(xy), axis=-1)
    never = [JOINT_NAMES[j] for j in range(NUM_JOINTS) if not seen[:, j].any()]
    if never:
        shown = ", ".join(never[:8]) + (f" and {len(never) - 8} more" if len(never) > 8 else "")
        raise PoseError(
            f"OpenPose {str(path)!r}: no frame has a confident ({min_confidence}) observation "
            f"of {shown}; run OpenPose with --hand for hand joints, or lower min_confidence"
        )
    frame_idx = np.arange(len(files), dtype=np.float64)
    for j in range(NUM_JOINTS):
        ok = seen[:, j]
        if not ok.all():
            for d in range(2):
                xy[:, j, d] = np.interp(frame_idx, frame_idx[ok], xy[ok, j, d])
    if not normalize:
        return xy.astype(np.float32)
    try:
        return pats_normalize(xy)
    except PoseError as err:
        raise PoseError(f"OpenPose {str(path)!r}: {err}") from None
