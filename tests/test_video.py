"""Tests of video in (personalize.data.video): mapping, tracking, gaps, bad input, real pixels.

The synthetic tests need neither PyAV nor MediaPipe. The bad-input tests need PyAV (they make
their own small videos with it); the real-pixel tests need the ``video`` extra and the fixture
``../shared/fixtures/video/street.mp4`` and are skipped without them.
"""

from __future__ import annotations

import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from personalize.data.poses import FPS, SHOULDER_WIDTH
from personalize.data.video import VideoDependencyError, track_person
from personalize.data.video.landmarks import FrameLandmarks
from personalize.data.video.mapping import (
    MEDIAPIPE_TO_BODY25,
    assign_hands,
    body25_from_mediapipe,
    coarse_hand,
    pats_from_mediapipe,
)
from personalize.data.video.pipeline import default_stride
from personalize.data.video.tracking import GapTooLong, fill_gaps, runs, select_person
from personalize.errors import AudioError, DataError, PersonalizeError, PoseError

FIXTURE = Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "video"
STREET = FIXTURE / "street.mp4"


# ----------------------------------------------------------------------------- hand-made data


def mp_pose(cx: float = 640.0, cy: float = 360.0, size: float = 1.0) -> np.ndarray:
    """A (33, 2) MediaPipe pose of a person facing the camera, centred at (cx, cy)."""
    p = np.zeros((33, 2))
    layout = {
        0: (0, -120), 2: (15, -130), 5: (-15, -130), 7: (30, -125), 8: (-30, -125),
        11: (80, -60), 12: (-80, -60),  # the person's left shoulder is on the image right
        13: (100, 20), 14: (-100, 20), 15: (90, 90), 16: (-90, 90),
        17: (100, 110), 18: (-100, 110), 19: (92, 115), 20: (-92, 115),
        21: (80, 105), 22: (-80, 105), 23: (50, 140), 24: (-50, 140),
    }  # fmt: skip
    for k, (x, y) in layout.items():
        p[k] = (cx + size * x, cy + size * y)
    for k in range(25, 33):
        p[k] = (cx + size * (20 if k % 2 else -20), cy + size * 300)
    return p


def mp_hand(wrist: np.ndarray, spread: float = 1.0) -> np.ndarray:
    """A (21, 2) hand whose wrist is at ``wrist``, fingers pointing down."""
    offsets = np.array([[0, 0]] + [[(f - 2) * 8 * spread, 10 + 8 * k] for f in range(5)
                                    for k in range(4)], dtype=np.float64)  # fmt: skip
    return wrist + offsets


def frame(cx=640.0, cy=360.0, size=1.0, hands=True, vis=0.9) -> FrameLandmarks:
    pose = mp_pose(cx, cy, size)
    return FrameLandmarks(
        pose=pose,
        visibility=np.full(33, vis),
        left_hand=mp_hand(pose[15]) if hands else None,
        right_hand=mp_hand(pose[16]) if hands else None,
    )


# ----------------------------------------------------------------------------- mapping


def test_mapping_onto_pats_joints():
    pose = mp_pose()
    vis = np.linspace(0.5, 1.0, 33)
    left, right = mp_hand(pose[15]), mp_hand(pose[16])
    joints, conf = pats_from_mediapipe(pose[None], vis[None], left[None], right[None])
    j = joints[0]
    np.testing.assert_allclose(j[0], (pose[11] + pose[12]) / 2)  # neck: mid-shoulders
    assert conf[0, 0] == pytest.approx(min(vis[11], vis[12]))
    for pats, mp in {1: 12, 2: 14, 3: 16, 4: 11, 5: 13, 6: 15, 7: 0, 8: 5, 9: 2}.items():
        np.testing.assert_allclose(j[pats], pose[mp], err_msg=f"PATS joint {pats}")
        assert conf[0, pats] == pytest.approx(vis[mp])
    np.testing.assert_allclose(j[10:31], left)  # LHandRoot + 20 left-hand joints
    np.testing.assert_allclose(j[31:52], right)
    assert np.all(conf[0, 10:] == 1.0)


def test_body25_table_covers_openpose_names():
    body = body25_from_mediapipe(mp_pose(), np.ones(33))
    assert body.shape == (25, 3)
    np.testing.assert_allclose(body[1, :2], (mp_pose()[11] + mp_pose()[12]) / 2)  # neck
    np.testing.assert_allclose(body[8, :2], (mp_pose()[23] + mp_pose()[24]) / 2)  # mid hip
    assert body[20].tolist() == [0, 0, 0] and body[23].tolist() == [0, 0, 0]  # small toes
    assert len(set(MEDIAPIPE_TO_BODY25.values())) == len(MEDIAPIPE_TO_BODY25)


def test_hands_go_to_the_nearest_wrist():
    pose = mp_pose()
    near_left, near_right = mp_hand(pose[15]), mp_hand(pose[16])
    assert assign_hands(near_right, near_left, pose) == (near_left, near_right)  # swapped
    left, right = assign_hands(None, near_left, pose)  # a "right" hand at the left wrist
    assert left is near_left and right is None
    assert assign_hands(near_left, None, pose) == (near_left, None)


def test_coarse_hand_follows_wrist_and_knuckles():
    w, pinky, index, thumb = (np.array(p, float) for p in ([0, 0], [10, 40], [-10, 40], [-20, 20]))
    hand = coarse_hand(w, pinky, index, thumb)
    assert hand.shape == (21, 2)
    np.testing.assert_allclose(hand[0], w)
    np.testing.assert_allclose(hand[5], index)  # index knuckle
    np.testing.assert_allclose(hand[17], pinky)  # little knuckle
    np.testing.assert_allclose(hand[4], thumb)  # thumb tip
    assert hand[8, 1] > hand[5, 1]  # fingertips beyond the knuckles


# ----------------------------------------------------------------------------- tracking


def test_runs_and_fill_gaps():
    seen = np.array([1, 1, 0, 0, 1, 0, 1], bool)
    assert runs(~seen) == [(2, 4), (5, 6)]
    values = np.arange(7, dtype=float) * 10
    filled = fill_gaps(values, seen, max_gap=2)
    np.testing.assert_allclose(filled, [0, 10, 20, 30, 40, 50, 60])
    with pytest.raises(GapTooLong) as info:
        fill_gaps(values, seen, max_gap=1)
    assert (info.value.start, info.value.stop) == (2, 4)
    edge = fill_gaps(values, np.array([0, 1, 1, 1, 1, 1, 0], bool), max_gap=1)
    assert edge[0] == 10 and edge[-1] == 50  # ends take the nearest seen value


def test_select_person_keeps_the_central_large_consistent_one():
    # Two people: a large one at the centre the whole time and a small one at the edge, with
    # the detector missing the central one in some frames. Frames 0..19.
    frames = []
    for t in range(20):
        dets = [[100.0 + t, 100.0, 80.0]]  # small, at the edge, walking
        if t % 5 != 2:
            dets.append([640.0, 360.0, 300.0])  # large, central
        frames.append(np.array(dets))
    sel = select_person(frames, (1280, 720))
    assert sel.tracks == 2
    for t in range(20):
        if t % 5 == 2:
            assert sel.chosen[t] == -1  # the kept person was not detected: a gap, not a swap
        else:
            assert frames[t][sel.chosen[t]][0] == 640.0
    assert sel.other_detections == 20


def test_select_person_does_not_follow_a_jump_to_someone_else():
    # One detection per frame (as Holistic gives): the detector jumps to a passer-by for
    # 3 frames and comes back. The jump becomes a gap.
    centres = [640.0] * 8 + [150.0] * 3 + [640.0] * 8
    frames = [np.array([[x, 360.0, 250.0 if x == 640 else 200.0]]) for x in centres]
    sel = select_person(frames, (1280, 720))
    assert sel.tracks == 2 and sel.other_detections == 3
    assert np.all(sel.chosen[8:11] == -1) and np.all(sel.chosen[:8] == 0)


def test_select_person_with_nobody():
    sel = select_person([np.zeros((0, 3))] * 4, (640, 480))
    assert sel.tracks == 0 and np.all(sel.chosen == -1)


def test_track_person_fills_short_gaps_and_trims():
    fps = 15.0
    frames = [FrameLandmarks()] * 3 + [frame(640 + t) for t in range(30)] + [FrameLandmarks()] * 2
    frames[10] = FrameLandmarks()  # a 1-frame dropout inside
    tracked = track_person(frames, (1280, 720), fps, max_gap_s=0.2)
    assert tracked.first == 3 and len(tracked.pixels) == 30  # leading/trailing trimmed
    # the dropout (kept frame 7) is interpolated between its neighbours and has confidence 0
    middle = (tracked.pixels[6, 0, 0] + tracked.pixels[8, 0, 0]) / 2
    np.testing.assert_allclose(tracked.pixels[7, 0, 0], middle)
    assert np.all(tracked.confidence[7] == 0) and np.all(tracked.confidence[6, :10] == 0.9)
    assert tracked.stats["filled_body_frames"] == 1 and tracked.stats["longest_gap_frames"] == 1
    assert np.all(np.isfinite(tracked.pixels))


def test_track_person_refuses_a_long_gap_naming_it():
    frames = [frame() for _ in range(20)] + [FrameLandmarks()] * 10 + [frame() for _ in range(20)]
    with pytest.raises(PoseError, match=r"from 1\.33 s to 2\.00 s \(analysed frames 20-29\)"):
        track_person(frames, (1280, 720), 15.0, max_gap_s=0.5, name="'v.mp4'")


def test_track_person_nobody_and_too_short():
    with pytest.raises(PoseError, match="nobody in view"):
        track_person([FrameLandmarks()] * 10, (640, 480), 15.0)
    with pytest.raises(PoseError, match="only"):
        track_person([frame() for _ in range(5)], (1280, 720), 15.0)


def test_hand_gaps_short_interpolated_long_laid_out():
    fps = 15.0
    frames = [frame(640 + 2 * t, hands=True) for t in range(40)]
    for t in (5, 6):  # short left-hand dropout
        frames[t] = FrameLandmarks(frames[t].pose, frames[t].visibility, None,
                                   frames[t].right_hand)  # fmt: skip
    for t in range(15, 40):  # right hand lost for good
        frames[t] = FrameLandmarks(frames[t].pose, frames[t].visibility, frames[t].left_hand,
                                   None)  # fmt: skip
    tracked = track_person(frames, (1280, 720), fps, max_gap_s=0.3)
    px, conf = tracked.pixels, tracked.confidence
    true_left = mp_hand(frames[5].pose[15])
    np.testing.assert_allclose(px[5, 10:31], true_left, atol=1e-6)  # rigid hand: exact
    assert conf[5, 10] == 0 and conf[4, 10] == 1
    assert tracked.stats["hand_from_body_frames_right"] == 25
    np.testing.assert_allclose(px[20, 31], frames[20].pose[16])  # laid out at the wrist
    assert np.all(conf[20, 31:] == 0)


def test_normalization_and_resampling_of_tracked_poses():
    from personalize.data.poses import normalize
    from personalize.data.speaker_dir import resample_poses

    frames = [frame(600 + t, size=1.5) for t in range(50)]  # 50 analysed frames at 25 fps
    tracked = track_person(frames, (1280, 720), 25.0)
    poses = resample_poses(normalize(tracked.pixels), 25.0)
    assert poses.shape == (30, 52, 2)  # 2 s at 15 fps
    np.testing.assert_allclose(np.linalg.norm(poses[:, 1], axis=-1), SHOULDER_WIDTH, rtol=1e-5)
    np.testing.assert_allclose(poses[:, 0, 1], 360 - 60 * 1.5)  # the neck keeps its pixels
    assert default_stride(50) == 3 and default_stride(30) == 2 and default_stride(25) == 1
    assert default_stride(29.97) == 1 and default_stride(60) == 4


def test_unknown_landmarker_is_refused_first(tmp_path):
    from personalize.data.video import extract_video
    from personalize.errors import ConfigError

    with pytest.raises(ConfigError, match="landmarker"):
        extract_video(tmp_path / "missing.mp4", landmarker="openpose")


def test_missing_extra_names_the_install(monkeypatch, tmp_path):
    from personalize.data.video import decode, landmarks

    monkeypatch.setitem(sys.modules, "av", None)
    monkeypatch.setitem(sys.modules, "mediapipe", None)
    with pytest.raises(VideoDependencyError, match=r'pip install "personalize\[video\]"'):
        decode.require_av()
    with pytest.raises(VideoDependencyError, match=r'pip install "personalize\[video\]"'):
        landmarks.require_mediapipe()
    assert issubclass(VideoDependencyError, PersonalizeError)


# ----------------------------------------------------------------------------- bad input


def make_video(path: Path, *, frames=20, audio=True, video=True, size=(64, 48), fps=10) -> Path:
    """A small black video (mpeg4) with a 440 Hz tone (AAC), made with PyAV."""
    av = pytest.importorskip("av")
    with av.open(str(path), mode="w") as c:
        vs = c.add_stream("mpeg4", rate=fps) if video else None
        if vs is not None:
            vs.width, vs.height, vs.pix_fmt = size[0], size[1], "yuv420p"
        aus = c.add_stream("aac", rate=16000) if audio else None
        if aus is not None:
            aus.layout = "mono"
        if vs is not None:
            for _ in range(frames):
                img = np.zeros((size[1], size[0], 3), np.uint8)
                for pkt in vs.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                    c.mux(pkt)
            for pkt in vs.encode(None):
                c.mux(pkt)
        if aus is not None:
            n = int(16000 * frames / fps)
            tone = (0.2 * np.sin(2 * np.pi * 440 * np.arange(n) / 16000)).astype(np.float32)
            for start in range(0, n, 1024):
                chunk = tone[None, start : start + 1024]
                fr = av.AudioFrame.from_ndarray(chunk, format="fltp", layout="mono")
                fr.sample_rate = 16000
                fr.pts = start
                fr.time_base = Fraction(1, 16000)
                for pkt in aus.encode(fr):
                    c.mux(pkt)
            for pkt in aus.encode(None):
                c.mux(pkt)
    return path


@pytest.fixture
def av_installed():
    return pytest.importorskip("av")


def test_text_file_named_mp4(tmp_path, av_installed):
    from personalize.data.video import probe

    fake = tmp_path / "talk.mp4"
    fake.write_text("this is not a video\n")
    with pytest.raises(DataError, match="not a readable video"):
        probe(fake)
    with pytest.raises(DataError, match="does not exist"):
        probe(tmp_path / "missing.mp4")


def test_no_video_stream(tmp_path, av_installed):
    from personalize.data.video import probe

    only_audio = make_video(tmp_path / "a.mp4", video=False)
    with pytest.raises(DataError, match="no video stream"):
        probe(only_audio)


def test_no_audio_track(tmp_path, av_installed):
    from personalize.data.video import extract_video

    silent = make_video(tmp_path / "v.mp4", audio=False)
    with pytest.raises(AudioError, match="no audio track"):
        extract_video(silent)  # refused before any landmark model is loaded


def test_truncated_file(tmp_path, av_installed):
    from personalize.data.video import decode

    if not STREET.is_file():
        pytest.skip(f"video fixture not found at {STREET}")
    data = STREET.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="truncated|not a readable video"):
        info = decode.probe(cut)
        for _ in decode.iter_frames(info, 5):
            pass


@pytest.fixture(scope="module")
def mediapipe_installed():
    pytest.importorskip("av")
    pytest.importorskip("mediapipe")
    from personalize.data.video.landmarks import require_mediapipe

    try:
        require_mediapipe()
    except VideoDependencyError as error:
        pytest.skip(str(error))


def test_nobody_in_view_writes_nothing(tmp_path, mediapipe_installed):
    from personalize.cli.video import extract

    black = make_video(tmp_path / "black.mp4", frames=20)
    out = tmp_path / "speaker"
    with pytest.raises(PoseError, match="nobody in view"):
        extract([black], out, as_json=True)
    assert not out.exists()


# ----------------------------------------------------------------------------- real pixels


@pytest.fixture(scope="module")
def street(mediapipe_installed):
    from personalize.data.video import extract_video

    if not STREET.is_file():
        pytest.skip(f"video fixture not found at {STREET}")
    return extract_video(STREET, max_seconds=2.0)


def test_street_extraction(street):
    q = street.quality
    assert street.poses.shape[1:] == (52, 2) and np.all(np.isfinite(street.poses))
    assert abs(len(street.poses) - 2.0 * FPS) <= 1  # 2 s of 50 fps video at 15 fps
    # 167 at the analysed frames; resampling to 15 fps interpolates between two of them
    shoulder_units = np.linalg.norm(street.poses[:, 1], axis=-1)
    np.testing.assert_allclose(shoulder_units, SHOULDER_WIDTH, rtol=0.02)
    assert street.confidence.shape == street.poses.shape[:2]
    assert 0 <= street.confidence.min() and street.confidence.max() <= 1
    assert abs(len(street.audio) / 100 - len(street.poses) / FPS) < 0.1  # matching length
    assert q.analysis_fps == pytest.approx(50 / 3) and q.analysed_frames == 34
    assert q.frames_with_body >= 30 and q.mean_body_confidence > 0.5
    # one consistent person: the neck moves with the person and the panning camera, but never
    # jumps across the street to someone else (the others stand 300+ px away)
    steps = np.linalg.norm(np.diff(street.pixels[:, 0], axis=0), axis=-1)
    assert steps.max() < 0.15 * q.height
    assert q.other_detections <= 2
    exp = street.clip()
    assert exp.num_frames == len(street.poses)


def test_street_saved_clip_loads_and_renders_over_video(street, tmp_path):
    from personalize.data.speaker_dir import load_speaker_dir
    from personalize.render_video import render_over_video

    street.save(tmp_path / "street_speaker")
    exp = load_speaker_dir(tmp_path / "street_speaker", "street")
    np.testing.assert_allclose(exp.clips[0].poses, street.poses, atol=1e-5)
    out = render_over_video(tmp_path / "street_speaker" / "street.npz", STREET,
                            tmp_path / "over", max_side=320)  # fmt: skip
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == len(street.poses)


# ----------------------------------------------------------------------------- progress in a log


def test_extraction_progress_without_a_terminal_is_plain_lines(monkeypatch, capsys):
    from personalize.cli.video import _progress
    from personalize.progress import INTERVAL_ENV

    monkeypatch.setenv(INTERVAL_ENV, "0")  # a line per frame (the default is one per 30 s)
    shown, update = _progress("extracting talk.mp4", True)  # stderr is captured: no terminal
    with shown:
        for done in (1, 2, 3):
            update(done, 3)
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(",")[0] for line in lines[:3]] == [
        f"extracting talk.mp4: frame {k}/3" for k in (1, 2, 3)
    ]
    assert "elapsed, about" in lines[0] and "left" in lines[0]
    assert lines[3].startswith("extracting talk.mp4: done, 3 frames in ") and len(lines) == 4
    assert _progress("quiet", False)[1] is None  # --json: no progress at all


def test_extract_command_in_a_log_writes_progress_lines(mediapipe_installed, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from personalize.cli import app
    from personalize.progress import INTERVAL_ENV

    if not STREET.is_file():
        pytest.skip(f"video fixture not found at {STREET}")
    monkeypatch.setenv(INTERVAL_ENV, "0")
    result = CliRunner().invoke(
        app, ["extract", str(STREET), "--out", str(tmp_path / "street"), "--landmarker", "pose"]
    )
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    assert any(line.startswith("extracting street.mp4: frame 1/") for line in lines), lines
    assert any(line.startswith("extracting street.mp4: done, ") for line in lines), lines
    assert (tmp_path / "street" / "street.npz").is_file()
