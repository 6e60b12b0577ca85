"""Speaker folders on disk: audio files paired with poses → :class:`Experience` (SPEC 9).

The layout ``personalize synth`` writes and ``--data`` reads::

    <data_dir>/<speaker>/train/<clip>.wav     audio: .wav, .flac, .mp3 or .ogg
    <data_dir>/<speaker>/train/<clip>.npz     poses: key "poses", (T, 52, 2) or (T, 104);
                                              optional key "fps" (default 15)
    <data_dir>/<speaker>/test/<clip>.flac     ... or a .npy array of poses,
    <data_dir>/<speaker>/test/<clip>/         ... or a folder of OpenPose JSON frames

Array poses are expected in the PATS ``pose/normalize`` convention (use
:func:`personalize.data.poses.normalize` on absolute pixel keypoints first); OpenPose frames are
normalized on reading. Poses at another frame rate than 15 fps are resampled in time by linear
interpolation. Audio features are computed from the audio file on every load; nothing is cached.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from personalize.data.audio import audio_features
from personalize.data.experience import Clip, Experience
from personalize.data.openpose import load_openpose
from personalize.data.pats import list_pats_speakers, load_pats
from personalize.data.poses import FPS, as_joints
from personalize.errors import DataError, PersonalizeError, PoseError, UnknownSpeakerError

AUDIO_SUFFIXES = (".wav", ".flac", ".mp3", ".ogg")
"""Audio file types a speaker folder may hold."""

POSE_SUFFIXES = (".npz", ".npy")
"""Pose array file types a speaker folder may hold (besides OpenPose folders)."""

SPLIT_NAMES = ("train", "test", "dev")
"""Folder names that mark a split folder inside a speaker folder."""


MAX_POSE_FRAMES = 6 * 3600 * FPS
"""Most pose frames one clip may have after resampling (6 hours at 15 fps, 135 MB of float32).

A bound, so that a corrupt ``fps`` (say 1e-9) is refused instead of asking for terabytes."""


def resample_poses(poses: np.ndarray, fps: float, target_fps: float = FPS) -> np.ndarray:
    """Resample ``(T, 52, 2)`` poses from ``fps`` to ``target_fps`` by linear interpolation.

    The clip keeps its duration: ``round(T * target_fps / fps)`` frames are sampled at
    ``k / target_fps`` seconds; samples past the last frame take its value.

    Raises:
        PoseError: poses of the wrong shape.
        DataError: a frame rate that is not a finite positive number, or a result longer than
            :data:`MAX_POSE_FRAMES`.
    """
    joints = as_joints(poses)
    for name, rate in (("fps", fps), ("target_fps", target_fps)):
        if isinstance(rate, bool) or not isinstance(rate, int | float | np.number):
            raise DataError(f"{name} must be a number, got {type(rate).__name__}")
        if not (np.isfinite(rate) and rate > 0):
            raise DataError(f"{name} must be a finite positive frame rate, got {rate}")
    if fps == target_fps or len(joints) == 0:
        return joints
    ratio = float(target_fps) / float(fps)
    step = float(fps) / float(target_fps)
    if not (np.isfinite(ratio) and np.isfinite(step)) or len(joints) * ratio > MAX_POSE_FRAMES:
        raise DataError(
            f"resampling {len(joints)} frames from {fps} to {target_fps} fps gives more than "
            f"{MAX_POSE_FRAMES} frames ({MAX_POSE_FRAMES // (3600 * FPS)} h); is the frame "
            "rate right?"
        )
    n_out = max(1, round(len(joints) * ratio))
    src = np.arange(n_out) * step
    i0 = np.clip(np.floor(src).astype(int), 0, len(joints) - 1)
    i1 = np.minimum(i0 + 1, len(joints) - 1)
    w = np.clip(src - i0, 0.0, 1.0)[:, None, None]
    out = joints[i0].astype(np.float64) * (1 - w) + joints[i1].astype(np.float64) * w
    return out.astype(np.float32)


def _fps_value(raw: np.ndarray, path: Path) -> float:
    arr = np.asarray(raw)
    if arr.size != 1 or not np.issubdtype(arr.dtype, np.number):
        raise DataError(f"pose file {str(path)!r}: 'fps' must be one number, got {arr!r}")
    fps = float(arr.reshape(()))
    if not np.isfinite(fps) or fps <= 0:
        raise DataError(f"pose file {str(path)!r}: 'fps' must be positive, got {fps}")
    return fps


def load_poses_file(path: str | Path, *, fps: float | None = None) -> np.ndarray:
    """Read a pose array file as ``(T, 52, 2)`` float32 poses at 15 fps.

    Files are read with ``allow_pickle=False``: an object array is refused, never unpickled.

    Args:
        path: a ``.npy`` array, or a ``.npz`` archive with the key ``poses`` (and optionally
            ``fps``), of shape ``(T, 52, 2)`` or ``(T, 104)`` (PATS x-then-y layout).
        fps: frame rate of the data when the file does not store one; default 15. An ``fps``
            stored in the file wins.

    Returns:
        ``(T, 52, 2)`` float32 poses, resampled to 15 fps if the data has another rate.

    Raises:
        DataError: missing, unreadable or corrupt file; an ``.npz`` without ``poses`` (the keys
            present are listed); an object array; a bad ``fps``.
        PoseError: a wrong shape, no frames, or NaN/inf values (the file is named).
    """
    p = Path(path)
    if p.is_dir():
        raise DataError(f"pose file {str(p)!r} is a folder, not a file")
    if not p.is_file():
        raise DataError(f"pose file {str(p)!r} does not exist")
    if p.suffix.lower() not in POSE_SUFFIXES:
        raise DataError(f"pose file {str(p)!r} is not a .npz or .npy file")
    rate = float(FPS if fps is None else fps)
    try:
        loaded = np.load(p, allow_pickle=False)
        if isinstance(loaded, np.lib.npyio.NpzFile):
            with loaded:
                if "poses" not in loaded.files:
                    raise DataError(
                        f"pose file {str(p)!r} has no 'poses' array; it holds "
                        f"{loaded.files or 'nothing'}. Save with np.savez(path, poses=poses)"
                    )
                raw = loaded["poses"]
                if "fps" in loaded.files:
                    rate = _fps_value(loaded["fps"], p)
        else:
            raw = loaded
    except DataError:
        raise
    except ValueError as err:
        if "object arrays" in str(err).lower():
            raise DataError(
                f"pose file {str(p)!r} holds an object array, which is never unpickled; save "
                "a float array of poses"
            ) from None
        raise DataError(f"pose file {str(p)!r} is corrupt or not a numpy file ({err})") from None
    except (OSError, EOFError, zipfile.BadZipFile) as err:
        raise DataError(f"pose file {str(p)!r} is corrupt or not a numpy file ({err})") from None
    if raw.dtype == object or not np.issubdtype(raw.dtype, np.number):
        raise DataError(f"pose file {str(p)!r} holds {raw.dtype} data; expected float poses")
    if fps is not None and not (np.isfinite(rate) and rate > 0):
        raise DataError(f"fps must be positive, got {fps}")
    try:
        joints = as_joints(raw)
    except PoseError as err:
        raise PoseError(f"pose file {str(p)!r}: {err}") from None
    if joints.ndim != 3 or len(joints) == 0:
        raise PoseError(f"pose file {str(p)!r} has poses of shape {raw.shape}; expected (T, 52, 2)")
    bad = ~np.isfinite(joints)
    if bad.any():
        frames = np.unique(np.argwhere(bad)[:, 0])
        raise PoseError(
            f"pose file {str(p)!r} has NaN/inf values in {len(frames)} frame(s) (first "
            f"{int(frames[0])}); interpolate or drop those frames"
        )
    return resample_poses(joints, rate)


# --------------------------------------------------------------------------- pairing


def _is_openpose_dir(path: Path) -> bool:
    return path.is_dir() and any(f.suffix.lower() == ".json" for f in path.iterdir())


def _pairs(folder: Path) -> tuple[list[tuple[Path, Path]], list[Path]]:
    """(audio, poses) pairs of a folder sorted by stem, and the audio files without poses."""
    audio: dict[str, Path] = {}
    for f in sorted(folder.iterdir()):
        if f.is_file() and f.suffix.lower() in AUDIO_SUFFIXES and not f.name.startswith("."):
            if f.stem in audio:
                raise DataError(
                    f"clip {f.stem!r} in {str(folder)!r} has two audio files "
                    f"({audio[f.stem].name}, {f.name}); keep one"
                )
            audio[f.stem] = f
    pairs, unpaired = [], []
    for stem, wav in sorted(audio.items()):
        candidates = [folder / f"{stem}{s}" for s in POSE_SUFFIXES]
        found = [c for c in candidates if c.is_file()]
        if _is_openpose_dir(folder / stem):
            found.append(folder / stem)
        if len(found) > 1:
            raise DataError(
                f"clip {stem!r} in {str(folder)!r} has several pose sources "
                f"({', '.join(c.name for c in found)}); keep one"
            )
        if found:
            pairs.append((wav, found[0]))
        else:
            unpaired.append(wav)
    return pairs, unpaired


def _names(paths: list[Path], limit: int = 5) -> str:
    shown = ", ".join(p.name for p in paths[:limit])
    return shown + (f" and {len(paths) - limit} more" if len(paths) > limit else "")


def _default_speaker(folder: Path) -> str:
    return folder.parent.name if folder.name in SPLIT_NAMES else folder.name


def load_speaker_dir(path: str | Path, speaker: str | None = None) -> Experience:
    """Load a folder of clip pairs (e.g. ``data/maher/train``) as an :class:`Experience`.

    Every audio file is paired with the pose file or OpenPose folder of the same stem; each pair
    becomes one clip. Audio features are computed with :func:`audio_features`.

    Args:
        path: a folder of ``<clip>.wav|.flac|.mp3|.ogg`` files with ``<clip>.npz``,
            ``<clip>.npy`` or ``<clip>/`` (OpenPose JSON) poses.
        speaker: the speaker's name; default the parent folder's name when the folder is named
            ``train``, ``test`` or ``dev``, else the folder's name.

    Returns:
        an :class:`Experience` with one clip per pair (sorted by stem) and ``source=path``.

    Raises:
        DataError: the folder is missing, holds no pairs (what it holds is listed), has audio
            files without poses, ambiguous clips, or a clip whose audio and pose durations
            disagree (the clip is named).
        PoseError: bad poses (the file is named).
        AudioError: unreadable or silent audio.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise DataError(f"speaker folder {str(folder)!r} does not exist")
    pairs, unpaired = _pairs(folder)
    if not pairs:
        splits = [s for s in SPLIT_NAMES if (folder / s).is_dir()]
        if splits:
            raise DataError(
                f"{str(folder)!r} is a speaker folder with {', '.join(s + '/' for s in splits)}; "
                f"pass one of them, e.g. {str(folder / splits[0])!r}"
            )
        pose_files = sorted(f for f in folder.iterdir() if f.suffix.lower() in POSE_SUFFIXES)
        if unpaired:
            found = f"{len(unpaired)} audio file(s) but no matching .npz, .npy or OpenPose folder"
            detail = f": {_names(unpaired)}"
        elif pose_files:
            found = f"{len(pose_files)} pose file(s) but no audio"
            detail = f": {_names(pose_files)}"
        else:
            found, detail = "no audio files", ""
        raise DataError(
            f"speaker folder {str(folder)!r} holds no clip pairs: {found}{detail}. Each "
            "<clip>.wav needs <clip>.npz (key 'poses') or a <clip>/ folder of OpenPose JSON"
        )
    if unpaired:
        raise DataError(
            f"speaker folder {str(folder)!r}: {len(unpaired)} audio file(s) have no poses: "
            f"{_names(unpaired)}; add <clip>.npz or a <clip>/ OpenPose folder, or move them out"
        )
    clips = []
    for wav, pose_path in pairs:
        poses = load_openpose(pose_path) if pose_path.is_dir() else load_poses_file(pose_path)
        feats = audio_features(wav)
        try:
            clips.append(Clip(audio=feats, poses=poses, name=str(wav.with_suffix(""))))
        except PersonalizeError as err:
            raise type(err)(
                f"{err}; check that {wav.name} and {pose_path.name} match (poses must be 15 fps,"
                " or store the rate under 'fps' in the .npz)"
            ) from None
    return Experience(speaker or _default_speaker(folder), tuple(clips), source=str(folder))


def _is_speaker_folder(folder: Path) -> bool:
    if any((folder / s).is_dir() for s in SPLIT_NAMES):
        return True
    try:
        return bool(_pairs(folder)[0])
    except DataError:  # ambiguous clips still make it a speaker folder
        return True


def _is_pats_root(path: Path) -> bool:
    return (path / "processed").is_dir()


def list_speakers(data_dir: str | Path) -> list[str]:
    """Speakers of a data folder, sorted.

    A speaker is a subfolder holding ``train/``, ``test/`` or ``dev/`` or clip pairs. For a
    PATS root (a folder with ``processed/``) this is :func:`list_pats_speakers`.

    Raises:
        DataError: if the folder does not exist.
    """
    root = Path(data_dir)
    if not root.is_dir():
        raise DataError(f"data folder {str(root)!r} does not exist")
    if _is_pats_root(root):
        return list_pats_speakers(root)
    return sorted(
        d.name
        for d in root.iterdir()
        if d.is_dir() and not d.name.startswith(".") and _is_speaker_folder(d)
    )


def load_speaker(data_dir: str | Path, speaker: str, split: str | None = "train") -> Experience:
    """Load one speaker's split from a data folder or a PATS root.

    Args:
        data_dir: a folder of speaker folders (``<data_dir>/<speaker>/<split>/``) or a PATS
            root (detected by its ``processed/`` folder; then :func:`load_pats` is used).
        speaker: the speaker's name.
        split: the split folder (``"train"``, ``"test"``, ``"dev"``), or None for all of them.

    Returns:
        the speaker's :class:`Experience`.

    Raises:
        UnknownSpeakerError: no such speaker (the known ones are listed).
        DataError: the split is missing (the ones present are listed), or bad data.
    """
    root = Path(data_dir)
    if root.is_dir() and _is_pats_root(root):
        return load_pats(root, speaker, split)
    known = list_speakers(root)
    if speaker not in known:
        raise UnknownSpeakerError(
            f"speaker {speaker!r} is not in {str(root)!r}; known speakers: "
            f"{', '.join(known) or 'none'}"
        )
    folder = root / speaker
    present = [s for s in SPLIT_NAMES if (folder / s).is_dir()]
    if split is None:
        if not present:
            return load_speaker_dir(folder, speaker)
        parts = [load_speaker_dir(folder / s, speaker) for s in present]
        exp = parts[0]
        for part in parts[1:]:
            exp = exp.concat(part)
        return Experience(speaker, exp.clips, source=str(folder))
    if not (folder / split).is_dir():
        raise DataError(
            f"speaker {speaker!r} in {str(root)!r} has no {split}/ folder; it has "
            f"{', '.join(s + '/' for s in present) or 'no split folders'}"
        )
    return load_speaker_dir(folder / split, speaker)
