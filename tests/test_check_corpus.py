"""The check corpus of bench/check_corpus.py: real PATS speaker statistics on the generator.

Skipped when ``../shared/reference/pats-stats`` (outside the project) is absent.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from personalize import synthetic

ROOT = Path(__file__).resolve().parents[1]
STATS = ROOT / ".." / "shared" / "reference" / "pats-stats" / "pats_speaker_stats.npz"

pytestmark = pytest.mark.skipif(not STATS.is_file(), reason="no ../shared/reference/pats-stats")

SMALL = dict(source_minutes=1.0, target_minutes=1.0, test_minutes=0.5)


@pytest.fixture(scope="module")
def check():
    sys.path.insert(0, str(ROOT / "bench"))
    import check_corpus

    return check_corpus


@pytest.fixture(scope="module")
def corpus(check):
    return check.make_check_corpus(0, **SMALL)


def test_inverse_kinematics_recovers_the_arm_angles(check) -> None:
    right = np.array([[20.0, 70.0, 10.0, 0.8]])
    left = np.array([[35.0, 110.0, -20.0, 0.6]])
    curl = np.zeros((1, 5))
    poses = synthetic.skeleton(right, left, curl, curl)
    joints = poses[0].astype(np.float64)
    joints[0] = 0.0  # the neck is absolute in the normalized layout; the others are relative
    for got, want in zip(check.arm_poses(joints), (right[0], left[0]), strict=True):
        np.testing.assert_allclose(np.array(got)[[0, 1, 3]], want[[0, 1, 3]], atol=0.01)
        # The hand axis is read from the hand root to the middle finger's base, which sits 5
        # units off the axis (58 along it): wrist flexion comes out atan(5/58) = 4.9 deg high.
        assert abs(got[2] - want[2] - 4.93) < 0.05


def test_speakers_take_the_real_statistics(check, corpus) -> None:
    stats = check.load_stats()
    assert corpus.names == (check.SOURCE, *check.TARGETS)
    for spk in corpus.speakers:
        real = stats[spk.name]
        assert len(spk.style.strokes) == len(real["pose_modes_8"])  # one stroke per real mode
        train = np.concatenate([c.audio for c in spk.train.clips]).astype(np.float64)
        np.testing.assert_allclose(train.mean(0), real["log_mel_400_mean"], atol=1e-3)
        np.testing.assert_allclose(train.std(0), np.sqrt(real["log_mel_400_var"]), rtol=1e-3)
        assert spk.train.source.startswith("check:pats-stats")
        # The rest pose is the real mean pose's arm angles.
        rest = check.arm_poses(check._joints_from_mean(real["pose_mean"]))
        assert (spk.style.rest_right, spk.style.rest_left) == rest


def test_the_check_corpus_is_a_pure_function_of_the_seed(check, corpus) -> None:
    again = check.make_check_corpus(0, **SMALL)
    assert synthetic.corpus_checksum(again) == synthetic.corpus_checksum(corpus)
    assert synthetic.corpus_checksum(check.make_check_corpus(1, **SMALL)) != (
        synthetic.corpus_checksum(corpus)
    )


def test_a_run_folder_refuses_a_source_of_another_schedule(check, tmp_path) -> None:
    from personalize.errors import ConfigError
    from personalize.source_cache import KEY_FILE

    source = tmp_path / "run" / "source"
    source.mkdir(parents=True)
    (source / "manifest.json").write_text("{}")
    (source / KEY_FILE).write_text(json.dumps(check.check_source_key(0, 250).to_json()))
    with pytest.raises(ConfigError, match="other settings"):
        check.run_check_benchmark(tmp_path / "run", ["adapter"], [0], pretrain_iterations=500)
    assert not (tmp_path / "run" / "config.json").exists()  # refused before writing anything
