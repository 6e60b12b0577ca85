"""Tests of the PATS loader (personalize.data.pats).

The real interval used here (``pats_root`` fixture, ../shared/fixtures/pats) is from PATS
(Ahuja et al.), licensed CC BY-NC 2.0; it is read in place for tests and never copied.
"""

from __future__ import annotations

import csv
import os
import pickle
import shlex
from collections import Counter
from pathlib import Path

import h5py
import numpy as np
import pytest

from personalize.data import list_pats_intervals, list_pats_speakers, load_pats, pats
from personalize.data.pats import PatsClip, hash_split, read_word_timings
from personalize.data.poses import SHOULDER_WIDTH, as_flat, normalize
from personalize.data.safe_pickle import decode_word_pickle
from personalize.errors import (
    ConfigError,
    DataError,
    PersonalizeError,
    PoseError,
    UnknownSpeakerError,
)

FIXTURE_ID = "cmu0000033570"
WORDS = ["hello", "there", "general", "kenobi"]


# --------------------------------------------------------------------------- crafted data


class _RunsShell:
    """Pickles to ``os.system("touch <marker>")``: unpickling it would run a command."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(str(self.marker))}",))


class _RunsEval:
    """Pickles to ``eval("open(<marker>, 'w')")``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (eval, (f"open({str(self.marker)!r}, 'w')",))


def _word_pickle(words: list[str], protocol: int = 4) -> bytes:
    # What pandas writes for an object column: an object array of shape (rows, 1).
    arr = np.empty((len(words), 1), dtype=object)
    arr[:, 0] = words
    return pickle.dumps(arr, protocol=protocol)


def _poses(t: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    absolute = rng.normal(0, 60, size=(t, 52, 2)) + np.array([640.0, 360.0])
    return normalize(absolute)


def write_interval(
    path: Path,
    frames: int = 30,
    *,
    audio_frames: int | None = None,
    seed: int = 0,
    word_payload: bytes | None = None,
    poses: np.ndarray | None = None,
) -> Path:
    """Write a PATS-style interval h5 with every group, including a pandas-like text/meta."""
    rng = np.random.default_rng(seed)
    ta = round(frames / 15 * 100) if audio_frames is None else audio_frames
    flat = as_flat(_poses(frames, seed) if poses is None else poses).astype(np.float64)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f["audio/log_mel_400"] = rng.normal(size=(ta, 64))
        f["audio/log_mel_512"] = rng.normal(size=(ta, 128))
        f["audio/silence"] = np.zeros(ta // 3, dtype=np.int64)
        f["pose/data"] = flat
        f["pose/normalize"] = flat
        f["pose/confidence"] = np.ones_like(flat)
        f["text/bert"] = rng.normal(size=(frames, 768)).astype(np.float32)
        f["text/w2v"] = rng.normal(size=(frames, 300))
        f["text/tokens"] = np.arange(frames, dtype=np.int64)
        meta = f.create_group("text/meta")
        meta.attrs.update({"nblocks": 2, "ndim": 2, "pandas_type": b"frame"})
        meta["axis0"] = np.array([b"Word", b"start_frame", b"end_frame"])
        meta["axis1"] = np.arange(len(WORDS))
        meta["block0_items"] = np.array([b"Word"])
        values = meta.create_dataset("block0_values", (1,), dtype=h5py.vlen_dtype(np.uint8))
        values[0] = np.frombuffer(word_payload or _word_pickle(WORDS), dtype=np.uint8)
        values.attrs.update({"CLASS": b"VLARRAY", "PSEUDOATOM": b"object", "transposed": 1})
        meta["block1_items"] = np.array([b"start_frame", b"end_frame"])
        edges = np.linspace(0, frames, len(WORDS) + 1).round()
        meta["block1_values"] = np.stack([edges[:-1], edges[1:]], axis=1)
    return path


def write_csv(root: Path, rows: list[tuple[str, str, str]]) -> None:
    with (root / "cmu_intervals_df.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["", "dataset", "delta_time", "end_time", "interval_id", "speaker", "start_time"]
        )
        for k, (speaker, interval, split) in enumerate(rows):
            writer.writerow([k, split, 2.0, "0:00:02", interval, speaker, "0:00:00"])


@pytest.fixture
def crafted_root(tmp_path: Path) -> Path:
    """A PATS root with speakers alice (a1..a5) and bob (b1, b2), a CSV and missing ids."""
    root = tmp_path / "pats"
    for k, interval in enumerate(["a1", "a2", "a3", "a4", "a5"]):
        write_interval(root / "processed" / "alice" / f"{interval}.h5", seed=k)
    for k, interval in enumerate(["b1", "b2"]):
        write_interval(root / "processed" / "bob" / f"{interval}.h5", seed=10 + k)
    (root / "processed" / "empty").mkdir()
    write_csv(
        root,
        [
            ("alice", "a1", "train"),
            ("alice", "a2", "train"),
            ("alice", "a3", "dev"),
            ("alice", "a4", "test"),
            ("alice", "a5", "train"),
            ("bob", "b1", "train"),
            ("bob", "b2", "test"),
        ],
    )
    with h5py.File(root / "missing_intervals.h5", "w") as f:
        f["intervals"] = np.array([b"a5"])
    return root


# --------------------------------------------------------------------------- the real fixture


def test_fixture_loads_109_frames(pats_root: Path) -> None:
    exp = load_pats(pats_root, "noah", split=None)
    assert exp.speaker == "noah"
    assert exp.source == f"pats:{pats_root}"
    assert len(exp.clips) == 1 and exp.num_frames == 109
    clip = exp.clips[0]
    assert isinstance(clip, PatsClip) and clip.interval_id == FIXTURE_ID
    assert clip.poses.shape == (109, 52, 2) and clip.poses.dtype == np.float32
    assert clip.audio.shape == (721, 64) and clip.audio.dtype == np.float32
    assert 95 <= len(clip.audio) / (109 / 15) <= 105  # ~100 audio frames per second
    assert clip.text is None and clip.words is None
    shoulder = np.linalg.norm(clip.poses[:, 1], axis=-1)  # PATS normalize: RShoulder at 167
    np.testing.assert_allclose(shoulder, SHOULDER_WIDTH, rtol=1e-3)


def test_fixture_without_csv_uses_hash_split(pats_root: Path) -> None:
    assert not (pats_root / "cmu_intervals_df.csv").exists()
    assert list_pats_speakers(pats_root) == ["noah"]
    split = hash_split(FIXTURE_ID)
    assert list_pats_intervals(pats_root, "noah", split) == [FIXTURE_ID]
    assert load_pats(pats_root, "noah", split).num_frames == 109
    other = next(s for s in ("train", "dev", "test") if s != split)
    with pytest.raises(DataError, match="no .* intervals"):
        load_pats(pats_root, "noah", other)


@pytest.mark.parametrize(("text", "dim"), [("bert", 768), ("w2v", 300)])
def test_fixture_text_features(pats_root: Path, text: str, dim: int) -> None:
    exp = load_pats(pats_root, "noah", None, text=text)
    assert exp.has_text and exp.text_dim == dim
    assert exp.clips[0].text.shape == (109, dim)


def test_fixture_word_timings(pats_root: Path) -> None:
    h5 = pats_root / "processed" / "noah" / f"{FIXTURE_ID}.h5"
    timings = read_word_timings(h5)
    assert timings.words is None and len(timings) == 23
    assert timings.start_frame[0] == 0 and timings.end_frame[-1] == 109
    assert np.all(timings.end_frame >= timings.start_frame)
    decoded = read_word_timings(h5, decode_words=True)
    assert decoded.words is not None and len(decoded.words) == 23
    assert decoded.words[:3] == ("it", "feels", "like")
    exp = load_pats(pats_root, "noah", None, words=True)
    assert exp.clips[0].words.words == decoded.words


def test_fixture_unknown_speaker_lists_known(pats_root: Path) -> None:
    with pytest.raises(UnknownSpeakerError, match="'maher'.*known speakers: noah"):
        load_pats(pats_root, "maher", None)


# --------------------------------------------------------------------------- crafted pickles


@pytest.mark.parametrize("kind", ["shell", "eval", "shell-inside-array"])
def test_crafted_pickle_never_runs(tmp_path: Path, kind: str) -> None:
    marker = tmp_path / "pwned"
    payload = {
        "shell": lambda: pickle.dumps(_RunsShell(marker)),
        "eval": lambda: pickle.dumps(_RunsEval(marker), protocol=2),
        "shell-inside-array": lambda: pickle.dumps(np.array([_RunsShell(marker)], dtype=object)),
    }[kind]()
    root = tmp_path / "pats"
    h5 = write_interval(root / "processed" / "eve" / "x1.h5", word_payload=payload)

    exp = load_pats(root, "eve", None)  # default: text/meta is not even read
    assert exp.num_frames == 30
    timings = read_word_timings(h5)  # default: numeric columns only
    assert len(timings) == len(WORDS) and timings.words is None
    assert not marker.exists()

    with pytest.raises(DataError, match="refuses"):
        read_word_timings(h5, decode_words=True)
    with pytest.raises(DataError, match="x1.h5"):
        load_pats(root, "eve", None, words=True)
    assert not marker.exists()


@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5])
def test_word_pickle_decoder_reads_every_protocol(protocol: int) -> None:
    words = decode_word_pickle(_word_pickle(WORDS, protocol))
    assert words.shape == (len(WORDS), 1)
    assert list(words[:, 0]) == WORDS
    assert list(decode_word_pickle(pickle.dumps(list(WORDS), protocol))) == WORDS


@pytest.mark.parametrize(
    "payload",
    [
        pickle.dumps({"a": 1}),  # a dict: not a word array
        pickle.dumps(np.array([1.5, 2.5])),  # float dtype
        pickle.dumps(np.array(["ok", 3], dtype=object)),  # non-str element
        pickle.dumps(Counter(WORDS)),  # a class outside the allow list
        b"not a pickle at all",
    ],
)
def test_word_pickle_decoder_refuses_other_content(payload: bytes) -> None:
    with pytest.raises(DataError):
        decode_word_pickle(payload)


def test_crafted_words_round_trip(tmp_path: Path) -> None:
    h5 = write_interval(tmp_path / "pats" / "processed" / "amy" / "w.h5")
    timings = read_word_timings(h5, decode_words=True)
    assert timings.words == tuple(WORDS)
    assert timings.start_frame.tolist() == [0, 8, 15, 22]  # linspace(0, 30, 5) rounded
    assert timings.end_frame.tolist() == [8, 15, 22, 30]


# --------------------------------------------------------------------------- CSV and splits


def test_csv_splits_and_missing_intervals(crafted_root: Path) -> None:
    assert list_pats_speakers(crafted_root) == ["alice", "bob"]  # "empty" holds no .h5
    assert list_pats_intervals(crafted_root, "alice", "train") == ["a1", "a2"]  # a5 is missing
    assert list_pats_intervals(crafted_root, "alice", "dev") == ["a3"]
    assert list_pats_intervals(crafted_root, "alice", "test") == ["a4"]
    assert list_pats_intervals(crafted_root, "alice") == ["a1", "a2", "a3", "a4"]
    exp = load_pats(crafted_root, "alice", "train")
    assert [c.interval_id for c in exp.clips] == ["a1", "a2"]
    assert exp.num_frames == 60
    assert load_pats(crafted_root, "bob", "test").clips[0].interval_id == "b2"


def test_csv_interval_without_file_warns(crafted_root: Path) -> None:
    write_csv(crafted_root, [("bob", "b1", "train"), ("bob", "b9", "train")])
    with pytest.warns(UserWarning, match="1 of 2 train intervals"):
        assert list_pats_intervals(crafted_root, "bob", "train") == ["b1"]


def test_empty_split_is_an_error(crafted_root: Path) -> None:
    with pytest.raises(DataError, match="'bob' has no dev intervals.*cmu_intervals_df.csv"):
        load_pats(crafted_root, "bob", "dev")


def test_missing_intervals_as_vlen_strings(crafted_root: Path) -> None:
    with h5py.File(crafted_root / "missing_intervals.h5", "w") as f:
        f.create_dataset("intervals", data=["a1", "a2"], dtype=h5py.string_dtype())
    assert list_pats_intervals(crafted_root, "alice", "train") == ["a5"]


def test_missing_intervals_without_dataset(crafted_root: Path) -> None:
    with h5py.File(crafted_root / "missing_intervals.h5", "w") as f:
        f["ids"] = np.array([b"a1"])
    with pytest.raises(DataError, match="no dataset 'intervals'"):
        list_pats_intervals(crafted_root, "alice")


def test_csv_without_columns(crafted_root: Path) -> None:
    (crafted_root / "cmu_intervals_df.csv").write_text("speaker,split\nalice,train\n")
    with pytest.raises(DataError, match="lacks the columns"):
        list_pats_intervals(crafted_root, "alice", "train")


# hash_split of known ids, pinned: a change of the hash, its encoding or the bucket rule would
# move intervals between train and test (a silent leak into the evaluation data).
PINNED_HASH_SPLITS = {
    "cmu0000000000": "train",
    "cmu0000000002": "test",
    "cmu0000000006": "dev",
    "cmu0000000008": "test",
    "cmu0000000019": "dev",
    "cmu0000000035": "test",
    FIXTURE_ID: "train",
    "a1": "train",
    "": "train",
    "\u00e9": "dev",  # hashed as UTF-8
}


def test_hash_split_assignments_are_pinned() -> None:
    assert {i: hash_split(i) for i in PINNED_HASH_SPLITS} == PINNED_HASH_SPLITS


def test_hash_split_is_the_documented_sha256_bucket() -> None:
    """First 8 hex digits of SHA-256(id) modulo 10: 0-7 train, 8 dev, 9 test."""
    import hashlib

    names = {**dict.fromkeys(range(8), "train"), 8: "dev", 9: "test"}
    for k in range(200):
        interval_id = f"cmu{k:010d}"
        bucket = int(hashlib.sha256(interval_id.encode()).hexdigest()[:8], 16) % 10
        assert hash_split(interval_id) == names[bucket]


def test_hash_split_is_80_10_10() -> None:
    ids = [f"cmu{k:010d}" for k in range(3000)]
    counts = Counter(hash_split(i) for i in ids)
    assert counts == {"train": 2413, "dev": 295, "test": 292}  # pinned
    assert abs(counts["train"] / 3000 - 0.8) < 0.03
    assert abs(counts["dev"] / 3000 - 0.1) < 0.02
    assert abs(counts["test"] / 3000 - 0.1) < 0.02


def test_word_decoder_stays_importable_from_pats() -> None:
    assert pats.decode_word_pickle is decode_word_pickle
    assert pats.MAX_WORD_PICKLE_BYTES == 64 * 1024 * 1024


def test_max_intervals(crafted_root: Path) -> None:
    exp = load_pats(crafted_root, "alice", None, max_intervals=3)
    assert [c.interval_id for c in exp.clips] == ["a1", "a2", "a3"]
    with pytest.raises(ConfigError):
        load_pats(crafted_root, "alice", None, max_intervals=0)


# --------------------------------------------------------------------------- errors


def test_bad_options(crafted_root: Path) -> None:
    with pytest.raises(ConfigError, match="split 'val'"):
        load_pats(crafted_root, "alice", "val")
    with pytest.raises(ConfigError, match="text='glove'.*bert"):
        load_pats(crafted_root, "alice", "train", text="glove")


def test_root_errors(tmp_path: Path, crafted_root: Path) -> None:
    with pytest.raises(DataError, match="does not exist"):
        load_pats(tmp_path / "nowhere", "alice")
    with pytest.raises(DataError, match="no processed/ folder"):
        list_pats_speakers(tmp_path)
    with pytest.raises(DataError, match="processed/ folder itself"):
        list_pats_speakers(crafted_root / "processed")
    with pytest.raises(UnknownSpeakerError, match="known speakers: alice, bob"):
        list_pats_intervals(crafted_root, "carol")
    with pytest.raises(UnknownSpeakerError):
        load_pats(crafted_root, "empty", None)


def test_corrupt_interval_names_the_file(crafted_root: Path) -> None:
    (crafted_root / "processed" / "alice" / "a2.h5").write_bytes(b"this is not hdf5")
    with pytest.raises(DataError, match=r"a2\.h5.*corrupt"):
        load_pats(crafted_root, "alice", "train")


def test_missing_dataset_names_file_and_key(crafted_root: Path) -> None:
    with h5py.File(crafted_root / "processed" / "alice" / "a1.h5", "a") as f:
        del f["pose/normalize"]
    with pytest.raises(DataError, match=r"a1\.h5.*'pose/normalize'"):
        load_pats(crafted_root, "alice", "train")


def test_nan_poses_name_the_file(crafted_root: Path) -> None:
    poses = _poses(30, 0)
    poses[7, 3] = np.nan
    write_interval(crafted_root / "processed" / "alice" / "a1.h5", poses=poses)
    with pytest.raises(PoseError, match=r"a1\.h5.*NaN.*first 7"):
        load_pats(crafted_root, "alice", "train")


def test_nan_audio_names_the_file(crafted_root: Path) -> None:
    with h5py.File(crafted_root / "processed" / "alice" / "a2.h5", "a") as f:
        f["audio/log_mel_400"][3, 3] = np.nan
    with pytest.raises(DataError, match=r"a2\.h5.*log_mel_400.*NaN"):
        load_pats(crafted_root, "alice", "train")


def test_duration_mismatch_names_the_file(crafted_root: Path) -> None:
    write_interval(crafted_root / "processed" / "bob" / "b1.h5", audio_frames=400)
    with pytest.raises(DataError, match=r"b1\.h5.*disagree in duration"):
        load_pats(crafted_root, "bob", "train")


def test_errors_are_personalize_errors(crafted_root: Path) -> None:
    with pytest.raises(PersonalizeError):
        load_pats(crafted_root, "nobody")


def test_all_intervals_missing(crafted_root: Path) -> None:
    with h5py.File(crafted_root / "missing_intervals.h5", "w") as f:
        f["intervals"] = np.array([b"b1", b"b2"])
    with pytest.raises(DataError, match="every .h5 file is listed in missing_intervals.h5"):
        load_pats(crafted_root, "bob", None)
