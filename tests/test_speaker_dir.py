"""Tests of speaker folders on disk (personalize.data.speaker_dir)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from personalize.data import list_speakers, load_poses_file, load_speaker_dir
from personalize.data.poses import as_flat, normalize
from personalize.data.speaker_dir import load_speaker, resample_poses
from personalize.errors import DataError, PoseError, UnknownSpeakerError

SR = 16_000


def write_wav(path: Path, seconds: float, seed: int = 0) -> Path:
    """A chirp with noise, ``seconds`` long at 16 kHz."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    wave = 0.3 * np.sin(2 * np.pi * (150 + 200 * t) * t) + 0.02 * rng.normal(size=t.size)
    path.parent.mkdir(parents=True, exist_ok=True)
    sf.write(path, wave.astype(np.float32), SR)
    return path


def random_poses(frames: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return normalize(rng.normal(0, 60, size=(frames, 52, 2)) + np.array([640.0, 360.0]))


def write_clip(folder: Path, stem: str, seconds: float = 2.0, seed: int = 0, **npz) -> Path:
    write_wav(folder / f"{stem}.wav", seconds, seed)
    poses = npz.pop("poses", random_poses(round(seconds * 15), seed))
    np.savez(folder / f"{stem}.npz", poses=poses, **npz)
    return folder


def write_openpose_clip(folder: Path, stem: str, seconds: float = 2.0) -> np.ndarray:
    """A clip whose poses are an OpenPose folder; returns the absolute (T, 52, 2) poses."""
    write_wav(folder / f"{stem}.wav", seconds)
    frames = round(seconds * 15)
    rng = np.random.default_rng(1)
    poses = np.array([640.0, 300.0]) + rng.normal(0, 40, size=(frames, 52, 2))
    poses[:, 1] = poses[:, 0] + [-80.0, 0.0]
    body25 = {0: 1, 1: 2, 2: 3, 3: 4, 4: 5, 5: 6, 6: 7, 7: 0, 8: 15, 9: 16}
    (folder / stem).mkdir()
    for t in range(frames):
        body = np.zeros((25, 3))
        for joint, k in body25.items():
            body[k] = [*poses[t, joint], 0.9]
        entry = {"pose_keypoints_2d": body.ravel().tolist()}
        for key, first in (("hand_left_keypoints_2d", 10), ("hand_right_keypoints_2d", 31)):
            pts = np.concatenate([poses[t, first : first + 21], np.full((21, 1), 0.9)], axis=1)
            entry[key] = pts.ravel().tolist()
        (folder / stem / f"{stem}_{t:012d}_keypoints.json").write_text(
            json.dumps({"people": [entry]})
        )
    return poses


# --------------------------------------------------------------------------- load_poses_file


def test_poses_file_layouts(tmp_path: Path) -> None:
    poses = random_poses(20)
    np.savez(tmp_path / "a.npz", poses=as_flat(poses))  # (T, 104) PATS layout
    np.save(tmp_path / "b.npy", poses)
    np.testing.assert_allclose(load_poses_file(tmp_path / "a.npz"), poses, rtol=1e-6)
    np.testing.assert_allclose(load_poses_file(tmp_path / "b.npy"), poses, rtol=1e-6)
    assert load_poses_file(tmp_path / "b.npy").dtype == np.float32


def test_poses_file_is_resampled_to_15_fps(tmp_path: Path) -> None:
    ramp = np.arange(60, dtype=np.float32)[:, None, None] * np.ones((1, 52, 2), np.float32)
    np.savez(tmp_path / "p.npz", poses=ramp, fps=30)
    out = load_poses_file(tmp_path / "p.npz")
    assert out.shape == (30, 52, 2)  # 2 s at 15 fps
    np.testing.assert_allclose(out[:, 0, 0], np.arange(0, 60, 2))
    slow = resample_poses(ramp[:10], fps=10)  # up-sampling interpolates between frames
    assert slow.shape == (15, 52, 2)
    np.testing.assert_allclose(slow[:4, 0, 0], [0, 2 / 3, 4 / 3, 2], rtol=1e-5)
    np.save(tmp_path / "q.npy", ramp)
    assert load_poses_file(tmp_path / "q.npy", fps=60).shape == (15, 52, 2)


def test_npz_without_poses_lists_the_keys(tmp_path: Path) -> None:
    np.savez(tmp_path / "p.npz", keypoints=random_poses(5), fps=15)
    with pytest.raises(DataError, match=r"p\.npz.*no 'poses'.*\['keypoints', 'fps'\]"):
        load_poses_file(tmp_path / "p.npz")


def test_corrupt_npz_names_the_file(tmp_path: Path) -> None:
    (tmp_path / "p.npz").write_bytes(b"PK\x03\x04 truncated zip")
    with pytest.raises(DataError, match=r"p\.npz.*corrupt"):
        load_poses_file(tmp_path / "p.npz")
    (tmp_path / "q.npy").write_bytes(b"plain text")
    with pytest.raises(DataError, match=r"q\.npy.*corrupt"):
        load_poses_file(tmp_path / "q.npy")


def test_object_array_is_never_unpickled(tmp_path: Path) -> None:
    np.save(tmp_path / "o.npy", np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    with pytest.raises(DataError, match=r"o\.npy.*object array"):
        load_poses_file(tmp_path / "o.npy")


def test_nan_poses_name_the_file(tmp_path: Path) -> None:
    poses = random_poses(10)
    poses[4, 7, 1] = np.nan
    np.savez(tmp_path / "n.npz", poses=poses)
    with pytest.raises(PoseError, match=r"n\.npz.*NaN.*first 4"):
        load_poses_file(tmp_path / "n.npz")


def test_bad_shape_and_fps(tmp_path: Path) -> None:
    np.savez(tmp_path / "s.npz", poses=np.zeros((10, 17, 2)))
    with pytest.raises(PoseError, match=r"s\.npz.*\(10, 17, 2\)"):
        load_poses_file(tmp_path / "s.npz")
    np.savez(tmp_path / "f.npz", poses=random_poses(10), fps=-3)
    with pytest.raises(DataError, match=r"f\.npz.*'fps' must be positive"):
        load_poses_file(tmp_path / "f.npz")
    with pytest.raises(DataError, match="does not exist"):
        load_poses_file(tmp_path / "none.npz")


# --------------------------------------------------------------------------- load_speaker_dir


def test_pairs_become_clips(tmp_path: Path) -> None:
    folder = tmp_path / "data" / "maher" / "train"
    write_clip(folder, "b", seconds=2.0, seed=1)
    write_clip(folder, "a", seconds=3.0, seed=0)
    exp = load_speaker_dir(folder)
    assert exp.speaker == "maher"  # the parent of train/
    assert exp.source == str(folder)
    assert [Path(c.name).name for c in exp.clips] == ["a", "b"]
    assert [c.num_frames for c in exp.clips] == [45, 30]
    assert exp.clips[0].audio.shape[1] == 64 and 290 <= len(exp.clips[0].audio) <= 300
    np.testing.assert_allclose(exp.clips[1].poses, random_poses(30, 1), rtol=1e-6)
    assert load_speaker_dir(folder, speaker="someone").speaker == "someone"


def test_speaker_name_is_the_folder_when_not_a_split(tmp_path: Path) -> None:
    folder = write_clip(tmp_path / "noah_clips", "x")
    assert load_speaker_dir(folder).speaker == "noah_clips"


def test_fps_key_is_resampled_to_clip_length(tmp_path: Path) -> None:
    folder = tmp_path / "amy" / "train"
    write_clip(folder, "c", seconds=2.0, poses=random_poses(50), fps=25)
    assert load_speaker_dir(folder).clips[0].num_frames == 30


def test_openpose_folder_pairs_with_audio(tmp_path: Path) -> None:
    folder = tmp_path / "op_speaker" / "test"
    folder.mkdir(parents=True)
    absolute = write_openpose_clip(folder, "talk")
    exp = load_speaker_dir(folder)
    assert exp.speaker == "op_speaker" and exp.num_frames == 30
    np.testing.assert_allclose(exp.clips[0].poses, normalize(absolute), atol=1e-3)


def test_folder_without_pairs_says_what_it_found(tmp_path: Path) -> None:
    folder = tmp_path / "lonely"
    for stem in ("a", "b", "c"):
        write_wav(folder / f"{stem}.wav", 1.0)
    with pytest.raises(DataError, match=r"3 audio file\(s\) but no matching .*a\.wav, b\.wav"):
        load_speaker_dir(folder)
    only_poses = tmp_path / "poses_only"
    only_poses.mkdir()
    np.savez(only_poses / "a.npz", poses=random_poses(5))
    with pytest.raises(DataError, match=r"1 pose file\(s\) but no audio: a\.npz"):
        load_speaker_dir(only_poses)
    (tmp_path / "void").mkdir()
    with pytest.raises(DataError, match="no audio files"):
        load_speaker_dir(tmp_path / "void")


def test_audio_without_poses_among_pairs_is_an_error(tmp_path: Path) -> None:
    folder = write_clip(tmp_path / "s", "a")
    write_wav(folder / "orphan.flac", 1.0)
    with pytest.raises(DataError, match=r"1 audio file\(s\) have no poses: orphan\.flac"):
        load_speaker_dir(folder)


def test_two_pose_sources_are_ambiguous(tmp_path: Path) -> None:
    folder = write_clip(tmp_path / "s", "a")
    np.save(folder / "a.npy", random_poses(30))
    with pytest.raises(DataError, match=r"'a'.*several pose sources.*a\.npz, a\.npy"):
        load_speaker_dir(folder)


def test_mismatched_durations_name_the_clip(tmp_path: Path) -> None:
    folder = write_clip(tmp_path / "s", "short", seconds=2.0, poses=random_poses(60))
    with pytest.raises(DataError, match=r"disagree in duration.*s/short'.*short\.npz"):
        load_speaker_dir(folder)


def test_speaker_folder_instead_of_split_folder(tmp_path: Path) -> None:
    write_clip(tmp_path / "maher" / "train", "a")
    with pytest.raises(DataError, match=r"train/.*pass one of them"):
        load_speaker_dir(tmp_path / "maher")


def test_bad_npz_in_folder_names_the_file(tmp_path: Path) -> None:
    folder = write_clip(tmp_path / "s", "a")
    (folder / "a.npz").write_bytes(b"garbage")
    with pytest.raises(DataError, match=r"a\.npz"):
        load_speaker_dir(folder)


# --------------------------------------------------------------------------- data folders


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    root = tmp_path / "data"
    write_clip(root / "maher" / "train", "a", seed=0)
    write_clip(root / "maher" / "train", "b", seed=1)
    write_clip(root / "maher" / "test", "c", seed=2)
    write_clip(root / "flat", "x")  # clip pairs directly in the speaker folder
    (root / "notes").mkdir()
    (root / "notes" / "readme.txt").write_text("not a speaker")
    return root


def test_list_speakers(data_dir: Path) -> None:
    assert list_speakers(data_dir) == ["flat", "maher"]
    with pytest.raises(DataError, match="does not exist"):
        list_speakers(data_dir / "nope")


def test_load_speaker(data_dir: Path) -> None:
    assert len(load_speaker(data_dir, "maher").clips) == 2
    assert len(load_speaker(data_dir, "maher", "test").clips) == 1
    both = load_speaker(data_dir, "maher", None)
    assert len(both.clips) == 3 and both.source == str(data_dir / "maher")
    assert load_speaker(data_dir, "flat", None).num_frames == 30
    with pytest.raises(UnknownSpeakerError, match="'zoe'.*known speakers: flat, maher"):
        load_speaker(data_dir, "zoe")
    with pytest.raises(DataError, match="no dev/ folder; it has train/, test/"):
        load_speaker(data_dir, "maher", "dev")


def test_load_speaker_reads_a_pats_root(pats_root: Path) -> None:
    # PATS (CC BY-NC 2.0) fixture, read in place for tests only.
    assert list_speakers(pats_root) == ["noah"]
    assert load_speaker(pats_root, "noah", None).num_frames == 109
