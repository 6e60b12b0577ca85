"""Tests of the OpenPose JSON adapter (personalize.data.openpose)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from personalize.data import load_openpose
from personalize.data.poses import SHOULDER_WIDTH
from personalize.errors import ConfigError, DataError, PoseError

# PATS joint -> BODY_25 keypoint, written out independently of the module under test.
PATS_FROM_BODY25 = {0: 1, 1: 2, 2: 3, 3: 4, 4: 5, 5: 6, 6: 7, 7: 0, 8: 15, 9: 16}


def absolute_pose(seed: int = 0) -> np.ndarray:
    """A plausible (52, 2) absolute pose in pixels, neck at (640, 300)."""
    rng = np.random.default_rng(seed)
    pose = np.array([640.0, 300.0]) + rng.normal(0, 40, size=(52, 2))
    pose[0] = [640.0, 300.0]
    pose[1] = [560.0, 300.0]  # RShoulder 80 px right of the neck (image left)
    pose[4] = [720.0, 300.0]
    return pose


def person(pose: np.ndarray, conf: np.ndarray | None = None, hands: bool = True) -> dict:
    """An OpenPose ``people`` entry holding a (52, 2) PATS-layout pose."""
    conf = np.full(52, 0.9) if conf is None else conf
    body = np.zeros((25, 3))
    for joint, k in PATS_FROM_BODY25.items():
        body[k] = [*pose[joint], conf[joint]]
    body[8] = [640.0, 600.0, 0.8]  # mid hip: not part of the PATS layout
    entry = {"person_id": [-1], "pose_keypoints_2d": body.ravel().tolist()}
    if hands:
        for key, first in (("hand_left_keypoints_2d", 10), ("hand_right_keypoints_2d", 31)):
            idx = range(first, first + 21)
            pts = np.concatenate([pose[idx], conf[idx, None]], axis=1)
            entry[key] = pts.ravel().tolist()
    return entry


def write_frames(folder: Path, people: list[list[dict]], stem: str = "clip") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for t, ppl in enumerate(people):
        doc = {"version": 1.3, "people": ppl}
        (folder / f"{stem}_{t:012d}_keypoints.json").write_text(json.dumps(doc))
    return folder


def test_mapping_puts_keypoints_on_pats_joints(tmp_path: Path) -> None:
    body = np.zeros((25, 3))
    for k in range(25):
        body[k] = [100.0 + k, 200.0 + k, 0.9]
    left = np.array([[1000.0 + k, 1100.0 + k, 0.9] for k in range(21)])
    right = np.array([[2000.0 + k, 2100.0 + k, 0.9] for k in range(21)])
    entry = {
        "pose_keypoints_2d": body.ravel().tolist(),
        "hand_left_keypoints_2d": left.ravel().tolist(),
        "hand_right_keypoints_2d": right.ravel().tolist(),
    }
    folder = write_frames(tmp_path / "op", [[entry]])
    joints = load_openpose(folder, normalize=False)
    assert joints.shape == (1, 52, 2) and joints.dtype == np.float32
    expected = {
        0: (101, 201),  # Neck <- body 1
        3: (104, 204),  # RWrist <- body 4
        6: (107, 207),  # LWrist <- body 7
        7: (100, 200),  # Nose <- body 0
        8: (115, 215),  # REye <- body 15
        9: (116, 216),  # LEye <- body 16
        10: (1000, 1100),  # LHandRoot <- left hand 0
        11: (1001, 1101),  # LThumb1 <- left hand 1
        30: (1020, 1120),  # LLittle4 <- left hand 20
        31: (2000, 2100),  # RHandRoot <- right hand 0
        36: (2005, 2105),  # RIndex1 <- right hand 5
        51: (2020, 2120),  # RLittle4 <- right hand 20
    }
    for joint, xy in expected.items():
        np.testing.assert_allclose(joints[0, joint], xy, err_msg=f"joint {joint}")


def test_round_trip_of_a_pose_and_normalization(tmp_path: Path) -> None:
    poses = [absolute_pose(seed) for seed in range(3)]
    folder = write_frames(tmp_path / "op", [[person(p)] for p in poses])
    np.testing.assert_allclose(load_openpose(folder, normalize=False), np.stack(poses), atol=1e-3)
    normalized = load_openpose(folder)
    np.testing.assert_allclose(np.linalg.norm(normalized[:, 1], axis=-1), SHOULDER_WIDTH, rtol=1e-5)
    np.testing.assert_allclose(normalized[:, 0], [[640.0, 300.0]] * 3, atol=1e-3)


def test_low_confidence_frame_is_interpolated_not_zero(tmp_path: Path) -> None:
    poses = [absolute_pose(seed) for seed in range(3)]
    conf = np.full(52, 0.9)
    conf[3] = 0.05  # RWrist below min_confidence in the middle frame
    poses_written = [p.copy() for p in poses]
    poses_written[1][3] = [0.0, 0.0]  # what OpenPose writes for a lost point
    people = [[person(poses_written[0])], [person(poses_written[1], conf)], [person(poses[2])]]
    joints = load_openpose(write_frames(tmp_path / "op", people), normalize=False)
    np.testing.assert_allclose(joints[1, 3], (poses[0][3] + poses[2][3]) / 2, atol=1e-3)
    np.testing.assert_allclose(joints[1, 2], poses[1][2], atol=1e-3)  # the rest is untouched


def test_gaps_at_the_edges_take_the_nearest_value(tmp_path: Path) -> None:
    poses = [absolute_pose(seed) for seed in range(3)]
    people = [[person(poses[0], hands=False)], [person(poses[1])], [person(poses[2])]]
    joints = load_openpose(write_frames(tmp_path / "op", people), normalize=False)
    np.testing.assert_allclose(joints[0, 10:], poses[1][10:], atol=1e-3)


def test_frame_without_person_is_interpolated(tmp_path: Path) -> None:
    poses = [absolute_pose(seed) for seed in range(3)]
    people = [[person(poses[0])], [], [person(poses[2])]]
    joints = load_openpose(write_frames(tmp_path / "op", people), normalize=False)
    assert joints.shape == (3, 52, 2)
    np.testing.assert_allclose(joints[1], (poses[0] + poses[2]) / 2, atol=1e-3)


def test_no_person_anywhere_is_an_error(tmp_path: Path) -> None:
    folder = write_frames(tmp_path / "op", [[], []])
    with pytest.raises(PoseError, match=r"op'.*no person"):
        load_openpose(folder)
    single = next(folder.iterdir())
    with pytest.raises(PoseError, match=rf"{single.name}.*no person"):
        load_openpose(single)


def test_joint_never_seen_is_an_error(tmp_path: Path) -> None:
    people = [[person(absolute_pose(s), hands=False)] for s in range(2)]
    folder = write_frames(tmp_path / "op", people)
    with pytest.raises(PoseError, match=r"LHandRoot.*--hand"):
        load_openpose(folder)


def test_corrupt_json_names_the_file(tmp_path: Path) -> None:
    folder = write_frames(tmp_path / "op", [[person(absolute_pose())]] * 2)
    bad = sorted(folder.iterdir())[1]
    bad.write_text('{"people": [')
    with pytest.raises(PoseError, match=rf"{bad.name}.*not valid JSON"):
        load_openpose(folder)


def test_bad_keypoint_list_names_the_file(tmp_path: Path) -> None:
    entry = person(absolute_pose())
    entry["pose_keypoints_2d"] = entry["pose_keypoints_2d"][:-3]
    folder = write_frames(tmp_path / "op", [[entry]])
    with pytest.raises(PoseError, match=r"_keypoints\.json.*72 values; expected 75 or 54"):
        load_openpose(folder)


def test_frames_are_sorted_numerically(tmp_path: Path) -> None:
    folder = tmp_path / "op"
    folder.mkdir()
    for t in (1, 2, 10):  # without zero padding "10" sorts before "2" as text
        pose = absolute_pose()
        pose[:, 0] += t
        (folder / f"f{t}.json").write_text(json.dumps({"people": [person(pose)]}))
    joints = load_openpose(folder, normalize=False)
    np.testing.assert_allclose(joints[:, 0, 0] - 640.0, [1, 2, 10], atol=1e-3)


def test_single_file_and_path_errors(tmp_path: Path) -> None:
    folder = write_frames(tmp_path / "op", [[person(absolute_pose())]])
    assert load_openpose(next(folder.iterdir())).shape == (1, 52, 2)
    with pytest.raises(DataError, match="does not exist"):
        load_openpose(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no .json files"):
        load_openpose(tmp_path / "empty")
    with pytest.raises(ConfigError):
        load_openpose(folder, min_confidence=1.5)
