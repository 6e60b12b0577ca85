"""Tests of the 52-joint pose layout and its conversions (SPEC 2.1)."""

from __future__ import annotations

import numpy as np
import pytest

from personalize.data import poses as P
from personalize.errors import PersonalizeError, PoseError

SPEC_PARENTS = [
    -1, 0, 1, 2, 0, 4, 5, 0, 7, 7, 6, 10, 11, 12, 13, 10, 15, 16, 17, 10, 19, 20, 21, 10, 23,
    24, 25, 10, 27, 28, 29, 3, 31, 32, 33, 34, 31, 36, 37, 38, 31, 40, 41, 42, 31, 44, 45, 46,
    31, 48, 49, 50,
]  # fmt: skip


def _absolute_poses(t: int = 5, seed: int = 0) -> np.ndarray:
    """Absolute pixel keypoints ``(T, 52, 2)`` with a neck away from the origin."""
    rng = np.random.default_rng(seed)
    joints = rng.normal(0, 60, (t, 52, 2))
    joints[:, 0] = rng.uniform(300, 700, (t, 2))  # neck somewhere in the image
    joints[:, 1:] += joints[:, :1]
    return joints.astype(np.float32)


def test_layout_constants_match_spec():
    assert P.NUM_JOINTS == 52 and P.FPS == 15
    assert list(P.PARENTS) == SPEC_PARENTS
    assert P.JOINT_NAMES[:10] == (
        "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
        "Nose", "REye", "LEye",
    )  # fmt: skip
    assert P.JOINT_NAMES[10] == "LHandRoot" and P.JOINT_NAMES[31] == "RHandRoot"
    assert P.JOINT_NAMES[11] == "LThumb1" and P.JOINT_NAMES[51] == "RLittle4"
    assert P.MASKED_JOINTS == (0, 7, 8, 9)
    assert len(P.MODEL_JOINTS) == 48 and P.MODEL_DIM == 96
    assert not set(P.MODEL_JOINTS) & set(P.MASKED_JOINTS)


def test_flat_layout_is_x_then_y():
    flat = np.arange(3 * 104, dtype=np.float32).reshape(3, 104)
    joints = P.as_joints(flat)
    assert joints.shape == (3, 52, 2) and joints.dtype == np.float32
    # PATS: reshape(T, 2, 52): the first 52 values are x, the next 52 are y.
    np.testing.assert_array_equal(joints[:, :, 0], flat[:, :52])
    np.testing.assert_array_equal(joints[:, :, 1], flat[:, 52:])
    assert joints[1, 7, 0] == flat[1, 7] and joints[1, 7, 1] == flat[1, 52 + 7]


def test_flat_and_joint_round_trip():
    joints = _absolute_poses()
    flat = P.as_flat(joints)
    assert flat.shape == (5, 104)
    np.testing.assert_array_equal(P.as_joints(flat), joints)
    np.testing.assert_array_equal(P.as_flat(P.as_joints(flat)), flat)
    # Already (T, 52, 2): returned as is; extra leading dims are kept.
    np.testing.assert_array_equal(P.as_joints(joints), joints)
    batch = np.stack([joints, joints + 1])
    assert P.as_joints(P.as_flat(batch)).shape == (2, 5, 52, 2)


@pytest.mark.parametrize("shape", [(5, 103), (5, 52, 3), (5, 26, 2), (104, 5)])
def test_bad_pose_shapes_are_errors(shape):
    with pytest.raises(PoseError, match=r"\(T, 104\)"):
        P.as_joints(np.zeros(shape))
    assert issubclass(PoseError, PersonalizeError)


def test_normalize_sets_shoulder_167_and_keeps_neck_absolute():
    joints = _absolute_poses()
    out = P.normalize(joints)
    assert out.shape == (5, 52, 2) and out.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out[:, P.RSHOULDER], axis=-1), 167.0, rtol=1e-5)
    np.testing.assert_allclose(out[:, 0], joints[:, 0], rtol=1e-6)
    # Relative coordinates keep their direction and are scaled by one factor per frame.
    rel = joints[:, 1:] - joints[:, :1]
    scale = 167.0 / np.linalg.norm(rel[:, 0], axis=-1)
    np.testing.assert_allclose(out[:, 1:], rel * scale[:, None, None], rtol=1e-4, atol=1e-3)
    # The flat layout gives the same result; normalizing twice keeps relative joints.
    np.testing.assert_allclose(P.normalize(P.as_flat(joints)), out, rtol=1e-6)


def test_normalize_errors():
    joints = _absolute_poses()
    joints[2, P.RSHOULDER] = joints[2, 0]
    with pytest.raises(PoseError, match="frame 2"):
        P.normalize(joints)
    joints = _absolute_poses()
    joints[3, 5, 1] = np.nan
    with pytest.raises(PoseError, match="first in frame 3"):
        P.normalize(joints)


def test_neck_relative_zeroes_only_the_neck():
    joints = _absolute_poses()
    rel = P.neck_relative(joints)
    assert np.all(rel[:, 0] == 0)
    np.testing.assert_array_equal(rel[:, 1:], joints[:, 1:])
    assert np.all(joints[:, 0] != 0)  # input untouched


def test_model_vector_round_trip():
    poses = P.neck_relative(P.normalize(_absolute_poses()))
    vec = P.to_model_vector(poses)
    assert vec.shape == (5, 96) and vec.dtype == np.float32
    # 48 x values then 48 y values, in PATS joint order.
    np.testing.assert_array_equal(vec[:, :48], poses[:, P.MODEL_JOINTS, 0])
    np.testing.assert_array_equal(vec[:, 48:], poses[:, P.MODEL_JOINTS, 1])
    fill = poses.mean(0)
    back = P.from_model_vector(vec, fill=fill)
    np.testing.assert_array_equal(back[:, P.MODEL_JOINTS], poses[:, P.MODEL_JOINTS])
    assert np.all(back[:, 0] == 0)  # neck at the origin
    np.testing.assert_array_equal(back[:, [7, 8, 9]], np.broadcast_to(fill[[7, 8, 9]], (5, 3, 2)))
    assert np.all(P.from_model_vector(vec)[:, [7, 8, 9]] == 0)  # no fill: zeros
    with pytest.raises(PoseError, match="expected 96"):
        P.from_model_vector(np.zeros((5, 95)))


def test_pose_stats_encode_decode_round_trip():
    frames = P.normalize(_absolute_poses(t=200, seed=1))
    stats = P.PoseStats.fit(frames)
    assert stats.mean.shape == (96,) and stats.std.shape == (96,) and stats.fill.shape == (52, 2)
    z = stats.encode(frames)
    assert z.shape == (200, 96) and z.dtype == np.float32
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(z.std(0), 1, atol=1e-3)
    back = stats.decode(z)
    rel = P.neck_relative(frames)
    np.testing.assert_allclose(back[:, P.MODEL_JOINTS], rel[:, P.MODEL_JOINTS], atol=1e-3)
    np.testing.assert_allclose(
        back[:, [7, 8, 9]], np.broadcast_to(stats.fill[[7, 8, 9]], (200, 3, 2))
    )
    # Window batches keep their leading dimensions.
    assert stats.encode(frames.reshape(4, 50, 52, 2)).shape == (4, 50, 96)


def test_pose_stats_std_floor_and_errors():
    frames = np.repeat(P.normalize(_absolute_poses(t=1)), 10, axis=0)  # constant motion
    stats = P.PoseStats.fit(frames)
    assert np.all(stats.std == np.float32(1e-3))
    with pytest.raises(PoseError, match="at least 2"):
        P.PoseStats.fit(frames[:1])


def test_pose_stats_tensor_round_trip():
    stats = P.PoseStats.fit(P.normalize(_absolute_poses(t=50)))
    again = P.PoseStats.from_tensors(stats.to_tensors())
    for name in ("mean", "std", "fill"):
        np.testing.assert_array_equal(getattr(again, name), getattr(stats, name))
    tensors = stats.to_tensors()
    del tensors["std"]
    with pytest.raises(PoseError, match="std"):
        P.PoseStats.from_tensors(tensors)
    with pytest.raises(PoseError, match="wrong shape"):
        P.PoseStats.from_tensors({**stats.to_tensors(), "mean": np.zeros(95, np.float32)})


def test_check_finite_names_the_frame():
    arr = np.zeros((6, 52, 2), np.float32)
    P.check_finite(arr)
    arr[4, 3, 0] = np.inf
    with pytest.raises(PoseError, match="first in frame 4"):
        P.check_finite(arr, what="my poses")
