"""Which layout a data path has, and one speaker's data from it (what ``--data`` accepts).

A path that holds speech and poses has one of these layouts, tried in this order:

- ``"pats"``: a PATS root (it has ``processed/``); a split is PATS's own split, by hash.
- ``"data_dir"``: a data folder holding ``<speaker>/<split>/``, read from there.
- ``"speaker_clips"``: a data folder whose ``<speaker>/`` holds clip pairs; read whole.
- ``"speaker_dir"``: one speaker's folder holding ``<split>/``, read from there.
- ``"clips"``: a folder of clip pairs (``<clip>.wav`` + poses); read whole.

``personalize synth`` (:func:`personalize.synthetic.write_corpus`) writes a ``"data_dir"``.
The CLI and Python callers resolve paths through :func:`load_speaker_data` and
:func:`find_split`, so that both read the same data from the same path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from personalize.data.experience import Experience
from personalize.data.speaker_dir import (
    AUDIO_SUFFIXES,
    SPLIT_NAMES,
    _is_pats_root,
    list_speakers,
    load_speaker,
    load_speaker_dir,
)
from personalize.errors import DataError, UnknownSpeakerError

Layout = Literal["pats", "data_dir", "speaker_clips", "speaker_dir", "clips"]
"""The layouts a data path may have (see the module docstring)."""


def is_pats_root(path: str | Path) -> bool:
    """Whether ``path`` is a PATS root (a folder with ``processed/``, SPEC 2.4)."""
    return _is_pats_root(Path(path))


def data_layout(path: str | Path, speaker: str, split: str = "train") -> Layout:
    """The layout of ``path`` when reading ``speaker``'s ``split`` from it.

    Args:
        path: a PATS root, a data folder, one speaker's folder or a folder of clip pairs.
        speaker: the speaker to read; decides between a data folder and a clip folder.
        split: the split to read (``"train"``, ``"test"`` or ``"dev"``).

    Returns:
        one of :data:`Layout`.

    Raises:
        DataError: ``path`` is missing or is a file.
        UnknownSpeakerError: ``path`` is a data folder without ``speaker`` (the known speakers
            are listed).
    """
    root = Path(path)
    if not root.exists():
        raise DataError(f"data folder {str(root)!r} does not exist")
    if not root.is_dir():
        raise DataError(f"data must be a folder, got the file {str(root)!r}")
    if is_pats_root(root):
        return "pats"
    folder = root / speaker
    if folder.is_dir():
        if any((folder / s).is_dir() for s in SPLIT_NAMES):
            return "data_dir"
        return "speaker_clips"
    if (root / split).is_dir():
        return "speaker_dir"
    if not _has_audio_files(root):
        known = list_speakers(root)
        if known:
            raise UnknownSpeakerError(
                f"speaker {speaker!r} is not in {str(root)!r}; known speakers: {', '.join(known)}"
            )
    return "clips"


def load_speaker_data(path: str | Path, speaker: str, split: str = "train") -> Experience:
    """Load one speaker's ``split`` from a path of any layout :func:`data_layout` knows.

    Unlike :func:`~personalize.data.speaker_dir.load_speaker`, which needs a data folder or a
    PATS root, this also takes one speaker's folder (``maher/`` holding ``train/``) or a folder
    of clip pairs (``maher/train/``); a folder of clips is read whole, whatever ``split`` is.

    Args:
        path: a PATS root, a data folder, one speaker's folder or a folder of clip pairs.
        speaker: the speaker's name (a PATS speaker for a PATS root); the Experience's name.
        split: the split to read where the layout has splits.

    Returns:
        the speaker's :class:`Experience`.

    Raises:
        DataError: the path is missing or a file, the split is missing, or bad data.
        UnknownSpeakerError: no such speaker in a data folder or PATS root (the known ones
            are listed).
    """
    root = Path(path)
    layout = data_layout(root, speaker, split)
    if layout in ("pats", "data_dir"):
        return load_speaker(root, speaker, split)
    if layout == "speaker_clips":
        return load_speaker_dir(root / speaker, speaker)
    if layout == "speaker_dir":
        return load_speaker_dir(root / split, speaker)
    return load_speaker_dir(root, speaker)


def find_split(data_dir: str | Path, speaker: str, split: str) -> Experience | None:
    """``speaker``'s ``split`` in a data folder or a PATS root, or None when it has none.

    Used for what is optional: the held-out test split that scores a pretrained model, the
    train split the baselines need. A data folder has the split when
    ``<data_dir>/<speaker>/<split>/`` exists; a PATS root always has one (it splits every
    speaker by hash), so there loading may still fail when no interval falls in it.

    Raises:
        DataError: the split exists but cannot be loaded (or, for a PATS root, is empty).
        UnknownSpeakerError: a PATS root without ``speaker``.
    """
    root = Path(data_dir)
    if is_pats_root(root) or (root / speaker / split).is_dir():
        return load_speaker(root, speaker, split)
    return None


def _has_audio_files(folder: Path) -> bool:
    """Whether ``folder`` directly holds an audio file."""
    return any(f.is_file() and f.suffix.lower() in AUDIO_SUFFIXES for f in folder.iterdir())
