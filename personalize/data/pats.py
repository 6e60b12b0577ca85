"""PATS on disk: ``<root>/processed/<speaker>/<interval_id>.h5`` → :class:`Experience` (SPEC 2.4).

PATS (Pose-Audio-Transcript-Style, Ahuja et al.) is licensed CC BY-NC 2.0 and must be downloaded
by the user. Each interval file holds the groups ``audio`` (``log_mel_400`` ``(T_a, 64)`` at about
100 fps, ``log_mel_512``, ``silence``), ``pose`` (``data``, ``normalize``, ``confidence``, each
``(T, 104)`` at 15 fps) and ``text`` (``bert`` ``(T, 768)``, ``w2v`` ``(T, 300)``, ``tokens``,
``meta``).

Splits come from ``<root>/cmu_intervals_df.csv`` (columns ``speaker, interval_id, dataset``) when
it exists. Without it, each interval id is hashed (SHA-256 of the id; first 8 hex digits modulo
10): buckets 0-7 are ``train`` (80 %), 8 is ``dev`` (10 %) and 9 is ``test`` (10 %). The split
of an interval therefore never depends on which other files are present. Ids listed in
``<root>/missing_intervals.h5`` (dataset ``intervals``) are skipped.

``text/meta`` is a pandas table whose word column is a pickle. Nothing here ever unpickles:
the numeric start/end frame columns are read directly with h5py, and words are decoded only on
request, by :func:`~personalize.data.safe_pickle.decode_word_pickle` (its own module,
:mod:`personalize.data.safe_pickle`), a small decoder that walks the pickle's opcodes with
:mod:`pickletools` and accepts nothing but the reconstruction of an object array of strings. It
never imports a module or calls anything named in the file.
"""

from __future__ import annotations

import csv
import hashlib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from personalize.data.experience import Clip, Experience
from personalize.data.poses import as_joints
from personalize.data.safe_pickle import (  # both stay importable from here
    MAX_WORD_PICKLE_BYTES,  # noqa: F401
    decode_word_pickle,
)
from personalize.errors import (
    ConfigError,
    DataError,
    PersonalizeError,
    PoseError,
    UnknownSpeakerError,
)

SPLITS = ("train", "dev", "test")
"""PATS split names, as in the ``dataset`` column of ``cmu_intervals_df.csv``."""

TEXT_FEATURES = ("none", "bert", "w2v")
"""Values of ``load_pats(text=...)``."""

CSV_NAME = "cmu_intervals_df.csv"
MISSING_NAME = "missing_intervals.h5"


@dataclass(frozen=True)
class WordTimings:
    """Word timings of one PATS interval, from ``text/meta``.

    Attributes:
        start_frame: ``(N,)`` float64 first pose frame (15 fps) of each word, as stored.
        end_frame: ``(N,)`` float64 pose frame where each word ends, as stored.
        words: the ``N`` words, or None when they were not decoded.
    """

    start_frame: np.ndarray
    end_frame: np.ndarray
    words: tuple[str, ...] | None = None

    def __len__(self) -> int:
        return len(self.start_frame)


@dataclass(frozen=True)
class PatsClip(Clip):
    """A :class:`Clip` read from one PATS interval.

    Attributes:
        interval_id: the PATS interval id (file stem).
        words: word timings (with decoded words) when loaded with ``words=True``; None otherwise.
            :meth:`Clip.crop` returns a plain :class:`Clip` without them.
    """

    interval_id: str = ""
    words: WordTimings | None = None


# --------------------------------------------------------------------------- paths and splits


def _root(root: str | Path) -> Path:
    path = Path(root)
    if not path.exists():
        raise DataError(
            f"PATS root {str(path)!r} does not exist; pass the folder that holds processed/"
        )
    if not (path / "processed").is_dir():
        hint = "pass the folder that holds processed/<speaker>/<interval_id>.h5"
        if path.name == "processed" or any(path.glob("*/*.h5")):
            hint = f"this looks like the processed/ folder itself; pass {str(path.parent)!r}"
        raise DataError(f"{str(path)!r} is not a PATS root: it has no processed/ folder; {hint}")
    return path


def list_pats_speakers(root: str | Path) -> list[str]:
    """Speakers of a PATS root: folders of ``processed/`` that hold at least one ``.h5`` file.

    Raises:
        DataError: if the root does not exist or has no ``processed/`` folder.
    """
    processed = _root(root) / "processed"
    return sorted(
        d.name
        for d in processed.iterdir()
        if d.is_dir() and not d.name.startswith(".") and any(d.glob("*.h5"))
    )


def _speaker_dir(root: Path, speaker: str) -> Path:
    folder = root / "processed" / speaker
    if not folder.is_dir() or not any(folder.glob("*.h5")):
        known = list_pats_speakers(root)
        shown = ", ".join(known[:30]) + (" ..." if len(known) > 30 else "")
        raise UnknownSpeakerError(
            f"speaker {speaker!r} is not in the PATS root {str(root)!r}; "
            f"known speakers: {shown or 'none'}. Download that speaker or pick a known one"
        )
    return folder


def hash_split(interval_id: str) -> str:
    """The split of an interval when there is no CSV: SHA-256 bucket 0-7 train, 8 dev, 9 test."""
    bucket = int(hashlib.sha256(interval_id.encode("utf-8")).hexdigest()[:8], 16) % 10
    return "train" if bucket < 8 else ("dev" if bucket == 8 else "test")


def _check_split(split: str | None) -> None:
    if split is not None and split not in SPLITS:
        raise ConfigError(f"split {split!r} is unknown; use one of {', '.join(SPLITS)} or None")


def _read_csv_splits(root: Path, speaker: str) -> dict[str, str] | None:
    path = root / CSV_NAME
    if not path.is_file():
        return None
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            columns = reader.fieldnames or []
            needed = {"speaker", "interval_id", "dataset"}
            if not needed <= set(columns):
                raise DataError(
                    f"{str(path)!r} lacks the columns {sorted(needed - set(columns))}; "
                    f"found {columns}. Fix the CSV or remove it to split by hash"
                )
            return {
                row["interval_id"].strip(): row["dataset"].strip()
                for row in reader
                if row["speaker"].strip() == speaker
            }
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise DataError(f"cannot read {str(path)!r}: {err}; fix or remove the CSV") from None


def _read_missing(root: Path) -> set[str]:
    import h5py

    path = root / MISSING_NAME
    if not path.is_file():
        return set()
    try:
        with h5py.File(path, "r") as f:
            if "intervals" not in f or not isinstance(f["intervals"], h5py.Dataset):
                raise DataError(
                    f"{str(path)!r} has no dataset 'intervals' (found {sorted(f.keys())}); "
                    "it should list interval ids to skip, or remove the file"
                )
            data = f["intervals"][()]
    except OSError as err:
        raise DataError(f"cannot read {str(path)!r}: {err}; fix or remove the file") from None
    values = np.atleast_1d(np.asarray(data))
    if values.dtype.kind not in "SUO":
        raise DataError(
            f"{str(path)!r}: 'intervals' holds {values.dtype} values; expected interval id strings"
        )
    return {v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in values.ravel()}


def list_pats_intervals(root: str | Path, speaker: str, split: str | None = None) -> list[str]:
    """Interval ids of a speaker, sorted, minus those in ``missing_intervals.h5``.

    Args:
        root: the PATS root (the folder holding ``processed/``).
        speaker: a PATS speaker name, e.g. ``"noah"``.
        split: ``"train"``, ``"dev"``, ``"test"``, or None for every interval on disk. Splits
            come from ``cmu_intervals_df.csv`` when present, else from :func:`hash_split`.

    Returns:
        interval ids whose ``.h5`` file exists (possibly empty).

    Raises:
        DataError: bad root or unreadable CSV/missing-intervals file.
        UnknownSpeakerError: the speaker has no folder with ``.h5`` files.
        ConfigError: an unknown split name.
    """
    _check_split(split)
    base = _root(root)
    folder = _speaker_dir(base, speaker)
    missing = _read_missing(base)
    files = {p.stem for p in folder.glob("*.h5")}
    usable = files - missing
    if split is None:
        return sorted(usable)
    table = _read_csv_splits(base, speaker)
    if table is None:
        return sorted(i for i in usable if hash_split(i) == split)
    listed = {i for i, s in table.items() if s == split} - missing
    absent = listed - files
    if absent:
        warnings.warn(
            f"{len(absent)} of {len(listed)} {split} intervals of {speaker!r} listed in "
            f"{CSV_NAME} have no .h5 file (e.g. {sorted(absent)[0]!r}); they are skipped",
            stacklevel=2,
        )
    return sorted(listed & usable)


# --------------------------------------------------------------------------- loading


def _dataset(f: Any, key: str, path: Path) -> np.ndarray:
    import h5py

    obj = f.get(key)
    if not isinstance(obj, h5py.Dataset):
        raise DataError(
            f"PATS file {str(path)!r} has no dataset {key!r}; re-download the interval or add "
            f"its id to {MISSING_NAME}"
        )
    try:
        return np.asarray(obj[()])
    except OSError as err:
        raise DataError(f"PATS file {str(path)!r}: cannot read {key!r}: {err}") from None


def _load_interval(path: Path, speaker: str, text: str, words: bool) -> PatsClip:
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DataError(
            f"PATS file {str(path)!r} is corrupt or not HDF5 ({err}); re-download it or add "
            f"{path.stem!r} to {MISSING_NAME}"
        ) from None
    with f:
        audio = _dataset(f, "audio/log_mel_400", path)
        raw_poses = _dataset(f, "pose/normalize", path)
        feats = None if text == "none" else _dataset(f, f"text/{text}", path)
    try:
        poses = as_joints(raw_poses)
    except PoseError as err:
        raise PoseError(f"PATS file {str(path)!r}: pose/normalize: {err}") from None
    if not np.all(np.isfinite(poses)):
        frames = np.unique(np.argwhere(~np.isfinite(poses))[:, 0])
        raise PoseError(
            f"PATS file {str(path)!r}: pose/normalize has NaN/inf values in {len(frames)} frames "
            f"(first {int(frames[0])}); add {path.stem!r} to {MISSING_NAME} to skip it"
        )
    if audio.ndim != 2 or audio.shape[1] != 64 or not np.issubdtype(audio.dtype, np.number):
        raise DataError(
            f"PATS file {str(path)!r}: audio/log_mel_400 has shape {audio.shape} "
            f"({audio.dtype}); expected (T_a, 64) floats"
        )
    if not np.all(np.isfinite(audio)):
        raise DataError(
            f"PATS file {str(path)!r}: audio/log_mel_400 has NaN/inf values; add "
            f"{path.stem!r} to {MISSING_NAME} to skip it"
        )
    if feats is not None and not np.all(np.isfinite(feats.astype(np.float64))):
        raise DataError(f"PATS file {str(path)!r}: text/{text} has NaN/inf values")
    timings = read_word_timings(path, decode_words=True) if words else None
    try:
        return PatsClip(
            audio=audio.astype(np.float32),
            poses=poses,
            text=None if feats is None else feats.astype(np.float32),
            name=f"{speaker}/{path.stem}",
            interval_id=path.stem,
            words=timings,
        )
    except PersonalizeError as err:
        raise type(err)(f"PATS file {str(path)!r}: {err}") from None


def load_pats(
    root: str | Path,
    speaker: str,
    split: str | None = "train",
    *,
    text: str = "none",
    max_intervals: int | None = None,
    words: bool = False,
) -> Experience:
    """Load one PATS speaker as an :class:`Experience`, one clip per interval.

    Poses are ``pose/normalize`` (15 fps) and audio is ``audio/log_mel_400`` (about 100 fps).
    Nothing is ever unpickled unless ``words=True``, and then only through the restricted
    decoder :func:`decode_word_pickle`.

    Args:
        root: the PATS root (the folder holding ``processed/``).
        speaker: a PATS speaker name, e.g. ``"noah"``.
        split: ``"train"`` (default), ``"dev"``, ``"test"``, or None for every interval.
        text: optional frame-aligned text features: ``"none"`` (default), ``"bert"``
            (``(T, 768)``) or ``"w2v"`` (``(T, 300)``).
        max_intervals: load at most this many intervals (the first in id order); None for all.
        words: also read word timings with decoded words into each :class:`PatsClip`.

    Returns:
        an :class:`Experience` of :class:`PatsClip` s with ``source="pats:<root>"``.

    Raises:
        DataError: missing root or ``processed/`` folder, an empty split, a corrupt interval
            file (named), NaN audio, or a word pickle the safe decoder refuses.
        PoseError: NaN or badly shaped poses (the file is named).
        UnknownSpeakerError: the speaker is not in the root (the known ones are listed).
        ConfigError: an unknown ``split`` or ``text`` value, or a bad ``max_intervals``.
    """
    if text not in TEXT_FEATURES:
        raise ConfigError(f"text={text!r} is unknown; use one of {', '.join(TEXT_FEATURES)}")
    if max_intervals is not None and (isinstance(max_intervals, bool) or max_intervals < 1):
        raise ConfigError(f"max_intervals must be a positive integer or None, got {max_intervals}")
    base = _root(root)
    ids = list_pats_intervals(base, speaker, split)
    if not ids:
        where = f"{CSV_NAME}" if (base / CSV_NAME).is_file() else "the hash split (no CSV)"
        if split is None:
            raise DataError(
                f"speaker {speaker!r} has no usable intervals in {str(base)!r}: every .h5 file "
                f"is listed in {MISSING_NAME}"
            )
        raise DataError(
            f"speaker {speaker!r} has no {split} intervals in {str(base)!r} according to "
            f"{where}; use another split or split=None"
        )
    if max_intervals is not None:
        ids = ids[:max_intervals]
    folder = base / "processed" / speaker
    clips = [_load_interval(folder / f"{i}.h5", speaker, text, words) for i in ids]
    return Experience(speaker, tuple(clips), source=f"pats:{base}")


# --------------------------------------------------------------------------- text/meta


def _decode_names(values: np.ndarray) -> list[str]:
    return [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in values.ravel()]


def _is_vlarray(values: Any) -> bool:
    import h5py

    cls = values.attrs.get("CLASS", b"")
    cls = cls.decode("ascii", "replace") if isinstance(cls, bytes) else str(cls)
    return cls == "VLARRAY" or h5py.check_vlen_dtype(values.dtype) is not None


def read_word_timings(h5_path: str | Path, *, decode_words: bool = False) -> WordTimings:
    """Read the word timings of one PATS interval from its ``text/meta`` table.

    The numeric ``start_frame``/``end_frame`` columns are read directly with h5py. The words
    themselves are stored as a pickle; they are decoded only with ``decode_words=True``, and
    then by :func:`decode_word_pickle`, which refuses anything but a plain array of strings.

    Args:
        h5_path: a PATS interval file.
        decode_words: also decode the words (default False: ``words`` is None).

    Returns:
        the :class:`WordTimings` of the interval (frames at 15 fps).

    Raises:
        DataError: the file is unreadable, ``text/meta`` is missing or not a pandas frame
            table, the frame columns are absent, or the word pickle is refused.
    """
    import h5py

    path = Path(h5_path)
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DataError(f"PATS file {str(path)!r} is corrupt or not HDF5 ({err})") from None
    with f:
        meta = f.get("text/meta")
        if not isinstance(meta, h5py.Group):
            raise DataError(f"PATS file {str(path)!r} has no text/meta table of word timings")
        try:
            nblocks = int(meta.attrs["nblocks"])
        except (KeyError, TypeError, ValueError):
            raise DataError(
                f"PATS file {str(path)!r}: text/meta is not a pandas frame table (no nblocks)"
            ) from None
        numeric: dict[str, np.ndarray] = {}
        objects: dict[str, tuple[int, Any]] = {}
        for b in range(nblocks):
            items = _decode_names(_dataset(f, f"text/meta/block{b}_items", path))
            values = meta.get(f"block{b}_values")
            if values is None:
                raise DataError(f"PATS file {str(path)!r}: text/meta lacks block{b}_values")
            if _is_vlarray(values):  # pickled object column(s)
                for k, name in enumerate(items):
                    objects[name] = (k, values)
                continue
            arr = np.asarray(values[()])
            if arr.ndim != 2 or len(items) not in arr.shape:
                raise DataError(
                    f"PATS file {str(path)!r}: text/meta/block{b}_values has shape {arr.shape} "
                    f"for {len(items)} columns"
                )
            # pandas writes blocks as (rows, items) and sets "transposed"; else (items, rows).
            if not values.attrs.get("transposed", 1) or arr.shape[1] != len(items):
                arr = arr.T if arr.shape[0] == len(items) else arr
            for k, name in enumerate(items):
                numeric[name] = arr[:, k].astype(np.float64)
        missing = [c for c in ("start_frame", "end_frame") if c not in numeric]
        if missing:
            raise DataError(
                f"PATS file {str(path)!r}: text/meta has no numeric column(s) {missing}; found "
                f"{sorted(numeric) + sorted(objects)}"
            )
        start, end = numeric["start_frame"], numeric["end_frame"]
        words = None
        if decode_words:
            word_column = next((n for n in objects if n.lower() == "word"), None)
            if word_column is None:
                raise DataError(
                    f"PATS file {str(path)!r}: text/meta has no Word column; found "
                    f"{sorted(numeric) + sorted(objects)}"
                )
            k, values = objects[word_column]
            if values.shape != (1,):
                raise DataError(
                    f"PATS file {str(path)!r}: text/meta word block has {values.shape} rows; "
                    "expected one pickled array"
                )
            data = bytes(np.asarray(values[0], dtype=np.uint8).tobytes())
            try:
                table = decode_word_pickle(data)
            except DataError as err:
                raise DataError(f"PATS file {str(path)!r}: text/meta words: {err}") from None
            if table.ndim == 2:  # pandas pickles (rows, items) when "transposed" is set
                transposed = bool(values.attrs.get("transposed", 1))
                table = table if transposed else table.T
                if table.shape[1] <= k:
                    raise DataError(
                        f"PATS file {str(path)!r}: text/meta word block has shape "
                        f"{table.shape}, too few columns for {word_column!r}"
                    )
                table = table[:, k]
            row = [str(w) for w in table.ravel()]
            if len(row) != len(start):
                raise DataError(
                    f"PATS file {str(path)!r}: text/meta has {len(row)} words but "
                    f"{len(start)} timings"
                )
            words = tuple(row)
    return WordTimings(start_frame=start, end_frame=end, words=words)
