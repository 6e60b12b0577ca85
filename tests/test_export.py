"""Tests of gestures out (personalize.export): OpenPose JSON, pose images, speaker clips."""

from __future__ import annotations

import json

import numpy as np
import pytest

from personalize.data.openpose import load_openpose
from personalize.data.poses import SHOULDER_WIDTH, neck_relative, normalize
from personalize.data.speaker_dir import load_poses_file, load_speaker_dir
from personalize.errors import ConfigError, DataError, PoseError
from personalize.export import (
    canvas_keypoints,
    openpose_frames,
    write_openpose_json,
    write_pose_images,
    write_poses,
    write_speaker_clip,
)


def normalized_poses(frames: int = 12, seed: int = 0) -> np.ndarray:
    """Plausible PATS-normalized poses (shoulder exactly 167) from random pixel keypoints."""
    rng = np.random.default_rng(seed)
    px = np.array([640.0, 300.0]) + rng.normal(0, 60, size=(frames, 52, 2))
    px[:, 0] = [640.0, 300.0] + rng.normal(0, 5, size=(frames, 2))
    px[:, 1] = px[:, 0] + [-80.0, 3.0]
    return normalize(px)


def test_round_trip_through_openpose_importer(tmp_path):
    poses = normalized_poses()
    files = write_openpose_json(poses, tmp_path / "json", canvas=(640, 480))
    assert len(files) == len(poses) and files[0].name == "frame_000000_keypoints.json"
    back = load_openpose(tmp_path / "json")
    assert back.shape == poses.shape
    # Everything but the neck's absolute position (set by the canvas) comes back.
    np.testing.assert_allclose(neck_relative(back), neck_relative(poses), atol=0.05)
    np.testing.assert_allclose(np.linalg.norm(back[:, 1], axis=-1), SHOULDER_WIDTH, rtol=1e-4)


def test_round_trip_in_pixels_inverts_the_canvas_mapping(tmp_path):
    poses = normalized_poses(seed=3)
    pixels, mapping = canvas_keypoints(poses, (512, 384))
    write_openpose_json(poses, tmp_path / "j", canvas=(512, 384))
    back_px = load_openpose(tmp_path / "j", normalize=False)
    np.testing.assert_allclose(back_px, pixels, atol=1e-3)
    recovered = (back_px - np.asarray(mapping.neck)) / mapping.scale
    np.testing.assert_allclose(recovered[:, 1:], neck_relative(poses)[:, 1:], atol=1e-2)


def test_json_layout_is_openpose(tmp_path):
    poses = normalized_poses(frames=2)
    conf = np.full((2, 52), 0.75)
    write_openpose_json(poses, tmp_path / "j", canvas=(300, 200), confidence=conf)
    doc = json.loads((tmp_path / "j" / "frame_000001_keypoints.json").read_text())
    person = doc["people"][0]
    assert len(person["pose_keypoints_2d"]) == 75
    assert len(person["hand_left_keypoints_2d"]) == len(person["hand_right_keypoints_2d"]) == 63
    body = np.asarray(person["pose_keypoints_2d"]).reshape(25, 3)
    assert body[8].tolist() == [0, 0, 0] and body[11].tolist() == [0, 0, 0]  # no hips, legs
    assert np.all(body[[0, 1, 2, 3, 4, 5, 6, 7, 15, 16], 2] == 0.75)
    xy = body[[0, 1, 2, 3, 4, 5, 6, 7, 15, 16], :2]
    assert np.all((xy >= 0) & (xy <= [300, 200]))  # fitted inside the canvas
    assert doc["personalize"]["canvas"] == [300, 200] and doc["personalize"]["fps"] == 15


def test_fitted_scale_is_one_for_the_whole_sequence():
    poses = normalized_poses(frames=20, seed=1)
    pixels, mapping = canvas_keypoints(poses, (512, 512))
    shoulder_px = np.linalg.norm(pixels[:, 1] - pixels[:, 0], axis=-1)
    np.testing.assert_allclose(shoulder_px, SHOULDER_WIDTH * mapping.scale, rtol=1e-6)
    assert pixels.min() >= 0 and pixels.max() <= 512


def test_openpose_frames_maps_hands():
    px = np.arange(52 * 2, dtype=np.float64).reshape(1, 52, 2)
    body, left, right = openpose_frames(px)
    np.testing.assert_array_equal(left[0, :, :2], px[0, 10:31])
    np.testing.assert_array_equal(right[0, :, :2], px[0, 31:52])
    np.testing.assert_array_equal(body[0, 1, :2], px[0, 0])  # BODY_25 neck = PATS joint 0
    np.testing.assert_array_equal(body[0, 4, :2], px[0, 3])  # RWrist


def test_pose_images_are_openpose_colours_on_black(tmp_path):
    pytest.importorskip("PIL")
    from PIL import Image

    files = write_pose_images(normalized_poses(frames=3), tmp_path / "img", canvas=(256, 192))
    assert [f.name for f in files] == ["frame_000000.png", "frame_000001.png", "frame_000002.png"]
    img = np.asarray(Image.open(files[0]))
    assert img.shape == (192, 256, 3)
    assert (img.sum(-1) == 0).mean() > 0.8  # mostly black background
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    assert (255, 0, 0) in colours or (153, 0, 0) in colours  # the red of the right shoulder


def test_writers_refuse_and_write_nothing(tmp_path):
    with pytest.raises(PoseError):
        write_openpose_json(np.full((2, 52, 2), np.nan), tmp_path / "a")
    assert not (tmp_path / "a").exists()
    with pytest.raises(ConfigError):
        write_openpose_json(normalized_poses(2), tmp_path / "b", canvas=(4, 4))
    assert not (tmp_path / "b").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x.json").write_text("{}")
    with pytest.raises(DataError, match="not empty"):
        write_openpose_json(normalized_poses(2), tmp_path / "full")
    with pytest.raises(ConfigError, match="format"):
        write_poses(normalized_poses(2), tmp_path / "c", "bvh")
    with pytest.raises(ConfigError, match="folder"):
        write_poses(normalized_poses(2), tmp_path / "c.json", "openpose-json")


def test_write_poses_formats(tmp_path):
    poses = normalized_poses(4)
    npz = write_poses(poses, tmp_path / "g.npz", "npz", speaker="maher")
    np.testing.assert_allclose(load_poses_file(npz), poses)
    folder = write_poses(poses, tmp_path / "json", "openpose-json")
    assert len(list(folder.glob("*.json"))) == 4


def test_speaker_clip_loads_as_a_speaker_folder(tmp_path):
    poses = normalized_poses(frames=30)
    t = np.arange(16000 * 2) / 16000
    wave = (0.1 * np.sin(2 * np.pi * 220 * t)).astype(np.float32)
    wav, npz = write_speaker_clip(tmp_path / "me", "clip", poses, wave, 16000,
                                  extra={"confidence": np.ones((30, 52), np.float32)})  # fmt: skip
    assert wav.name == "clip.wav" and npz.name == "clip.npz"
    exp = load_speaker_dir(tmp_path / "me", "me")
    assert len(exp.clips) == 1
    np.testing.assert_allclose(exp.clips[0].poses, poses, atol=1e-6)
    with np.load(npz, allow_pickle=False) as z:
        assert z["confidence"].shape == (30, 52)
    with pytest.raises(DataError):
        write_speaker_clip(tmp_path / "me", "../x", poses, wave, 16000)
