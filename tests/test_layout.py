"""personalize.data.layout: which layout a data path has, and one speaker's data from it."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from personalize.data import data_layout, find_split, is_pats_root, load_speaker_data
from personalize.errors import DataError, UnknownSpeakerError

CORPUS = dict(seed=0, source_minutes=0.3, target_minutes=0.3, test_minutes=0.3, num_targets=1,
              clip_seconds=9.0)  # fmt: skip


@pytest.fixture(scope="module")
def corpus_dir(tmp_path_factory) -> Path:
    """The synthetic corpus as ``personalize synth`` writes it: lec_cosmic and one target."""
    from personalize import synthetic

    path = tmp_path_factory.mktemp("layout") / "data"
    return synthetic.write_corpus(synthetic.make_corpus(**CORPUS), path)


def same(a, b) -> bool:
    """Whether two Experiences hold the same clips (audio features and poses)."""
    return len(a.clips) == len(b.clips) and all(
        np.array_equal(x.audio, y.audio) and np.array_equal(x.poses, y.poses)
        for x, y in zip(a.clips, b.clips, strict=True)
    )


def test_every_layout_of_the_synthetic_corpus_reads_the_same_clips(corpus_dir, tmp_path):
    speaker = "lec_cosmic"
    reference = load_speaker_data(corpus_dir, speaker)
    assert reference.speaker == speaker and reference.clips
    assert data_layout(corpus_dir, speaker) == "data_dir"

    speaker_folder = corpus_dir / speaker  # maher/ holding train/ and test/
    clips = corpus_dir / speaker / "train"  # maher/train/ holding clip pairs
    flat = tmp_path / "flat"  # a data folder whose speaker folder holds the clips directly
    shutil.copytree(clips, flat / speaker)
    for path, layout in ((speaker_folder, "speaker_dir"), (clips, "clips"),
                         (flat, "speaker_clips")):  # fmt: skip
        assert data_layout(path, speaker) == layout
        exp = load_speaker_data(path, speaker, "train")
        assert exp.speaker == speaker and same(exp, reference), layout

    test = load_speaker_data(corpus_dir, speaker, "test")
    assert same(test, load_speaker_data(speaker_folder, speaker, "test"))
    assert not same(test, reference)


def test_find_split_is_none_only_where_the_layout_has_no_such_split(corpus_dir):
    target = next(d.name for d in corpus_dir.iterdir() if d.is_dir() and d.name != "lec_cosmic")
    assert same(
        find_split(corpus_dir, target, "test"), load_speaker_data(corpus_dir, target, "test")
    )
    assert find_split(corpus_dir, target, "dev") is None  # no dev/ folder
    assert find_split(corpus_dir / target, target, "test") is None  # not a data folder
    assert find_split(corpus_dir, "nobody", "train") is None


def test_unknown_speakers_and_bad_paths_name_what_was_found(corpus_dir, tmp_path):
    with pytest.raises(UnknownSpeakerError, match="nobody.*known speakers: .*lec_cosmic"):
        load_speaker_data(corpus_dir, "nobody")
    with pytest.raises(DataError, match="does not exist"):
        load_speaker_data(tmp_path / "missing", "lec_cosmic")
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    with pytest.raises(DataError, match="must be a folder"):
        data_layout(a_file, "lec_cosmic")
    with pytest.raises(DataError, match="has no dev/ folder"):
        load_speaker_data(corpus_dir, "lec_cosmic", "dev")


def test_pats_root_is_detected_and_read_through_load_pats(pats_root):
    from personalize.data import load_pats

    assert is_pats_root(pats_root) and data_layout(pats_root, "noah") == "pats"
    assert same(load_speaker_data(pats_root, "noah"), load_pats(pats_root, "noah", "train"))
    with pytest.raises(DataError):  # the fixture's one interval of noah falls in train
        find_split(pats_root, "noah", "test")
    with pytest.raises(UnknownSpeakerError, match="noah"):
        load_speaker_data(pats_root, "nobody")
