"""Hand-computed checks of personalize.metrics (SPEC 6)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from personalize import metrics
from personalize.data.poses import MASKED_JOINTS, MODEL_JOINTS, PoseStats
from personalize.errors import PoseError

MODEL = list(MODEL_JOINTS)


def _random_poses(shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 60.0, size=(*shape, 52, 2))


def _skeleton(frames: int = 4) -> np.ndarray:
    """True skeleton of size 100: every joint at (50, 20), RShoulder at (100, 0), neck far away.

    Neck-relative, the x-range is 100 only because the neck (at the origin) takes part; without
    it the range would be 50.
    """
    poses = np.zeros((frames, 52, 2))
    poses[:, :, :] = (50.0, 20.0)
    poses[:, 1] = (100.0, 0.0)
    poses[:, 0] = (640.0, 360.0)  # absolute neck position, as PATS stores it
    return poses


def _shift_model_joints(poses: np.ndarray, delta: tuple[float, float]) -> np.ndarray:
    out = poses.copy()
    out[..., MODEL, :] += np.asarray(delta)
    return out


# ----------------------------------------------------------------------------- identical input


def test_identical_inputs_score_perfectly() -> None:
    x = _random_poses((50,))
    scores = metrics.evaluate_poses(x, x)
    assert set(scores) == {"pck", "l1", "fid", "w1_speed", "w1_accel"}
    assert scores["pck"] == 1.0
    assert scores["l1"] == 0.0
    assert scores["fid"] == pytest.approx(0.0, abs=1e-6)
    assert scores["w1_speed"] == 0.0
    assert scores["w1_accel"] == 0.0
    assert all(isinstance(v, float) for v in scores.values())


# ----------------------------------------------------------------------------- PCK and L1


@pytest.mark.parametrize(
    ("shift", "expected"),
    [
        (5.0, 1.0),  # below both thresholds (10 and 20)
        (15.0, 0.5),  # above 0.1·100, below 0.2·100
        (10.0, 0.5),  # exactly on the 0.1 threshold: strictly-below rule, not correct
        (25.0, 0.0),  # above both
    ],
)
def test_pck_hand_computed(shift: float, expected: float) -> None:
    true = _skeleton()
    pred = _shift_model_joints(true, (shift, 0.0))
    assert metrics.pck(pred, true) == expected


def test_pck_range_includes_the_neck_at_the_origin() -> None:
    true = _skeleton()
    # Only the joints other than the neck span x in [50, 100]; the neck at 0 makes the size 100.
    pred = _shift_model_joints(true, (0.0, 15.0))
    assert metrics.pck(pred, true, alphas=(0.2,)) == 1.0
    assert metrics.pck(pred, true, alphas=(0.1,)) == 0.0


def test_pck_ignores_masked_joints() -> None:
    true = _skeleton()
    pred = true.copy()
    pred[:, list(MASKED_JOINTS)] += 1000.0
    assert metrics.pck(pred, true) == 1.0
    assert metrics.l1(pred, true) == 0.0


def test_pck_partial_joints() -> None:
    true = _skeleton(frames=2)
    pred = true.copy()
    pred[0, MODEL[:12]] += (30.0, 0.0)  # 12 of 48 joints wrong in one of two frames
    assert metrics.pck(pred, true) == pytest.approx(1.0 - 12 / 96)


@pytest.mark.parametrize(
    ("delta", "expected"),
    [((6.0, 0.0), 3.0), ((0.0, -6.0), 3.0), ((6.0, 6.0), 6.0), ((3.0, -5.0), 4.0)],
)
def test_l1_of_a_known_shift(delta: tuple[float, float], expected: float) -> None:
    true = _random_poses((7,))
    pred = _shift_model_joints(true, delta)
    assert metrics.l1(pred, true) == pytest.approx(expected)


def test_neck_absolute_position_does_not_matter() -> None:
    rng = np.random.default_rng(3)
    true = _random_poses((2, 20), seed=1)
    pred = true + rng.normal(0.0, 8.0, size=true.shape)
    base = metrics.evaluate_poses(pred, true)
    moved_pred, moved_true = pred.copy(), true.copy()
    moved_pred[..., 0, :] = rng.uniform(0, 1000, size=moved_pred[..., 0, :].shape)
    moved_true[..., 0, :] = rng.uniform(0, 1000, size=moved_true[..., 0, :].shape)
    moved = metrics.evaluate_poses(moved_pred, moved_true)
    for key, value in base.items():
        assert moved[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key


def test_flat_pats_layout_and_torch_tensors_are_accepted() -> None:
    torch = pytest.importorskip("torch")
    from personalize.data.poses import as_flat

    true = _random_poses((10,))
    pred = _shift_model_joints(true, (2.0, 2.0))
    assert metrics.l1(as_flat(pred), as_flat(true)) == pytest.approx(2.0, rel=1e-5)
    tensor = torch.tensor(pred, requires_grad=True)
    assert metrics.l1(tensor, torch.tensor(true)) == pytest.approx(2.0)


# ----------------------------------------------------------------------------- Fréchet / FID


def test_frechet_equal_covariances_is_squared_mean_gap() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 5))
    sigma = a @ a.T + np.eye(5)
    mu1, mu2 = rng.normal(size=5), rng.normal(size=5)
    expected = float(np.sum((mu1 - mu2) ** 2))
    assert metrics.frechet_distance(mu1, sigma, mu2, sigma) == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize(("m1", "s1", "m2", "s2"), [(0.0, 1.0, 3.0, 2.0), (-1.0, 0.5, 1.0, 4.0)])
def test_frechet_one_dimensional(m1: float, s1: float, m2: float, s2: float) -> None:
    # sigma is the variance; d² = (μ1 - μ2)² + (σ1 - σ2)² with σ the standard deviation.
    expected = (m1 - m2) ** 2 + (np.sqrt(s1) - np.sqrt(s2)) ** 2
    assert metrics.frechet_distance(m1, s1, m2, s2) == pytest.approx(expected)
    got = metrics.frechet_distance(np.array([m1]), np.array([[s1]]), np.array([m2]), [[s2]])
    assert got == pytest.approx(expected)


def test_frechet_diagonal_covariances() -> None:
    s1, s2 = np.diag([1.0, 4.0]), np.diag([9.0, 1.0])
    expected = (1 - 3) ** 2 + (2 - 1) ** 2 + 1.0  # + the mean gap (1, 0)
    assert metrics.frechet_distance([1, 0], s1, [0, 0], s2) == pytest.approx(expected)


def test_frechet_eps_fallback_on_singular_product(monkeypatch: pytest.MonkeyPatch) -> None:
    from scipy import linalg

    real_sqrtm = linalg.sqrtm
    calls: list[np.ndarray] = []

    def fake_sqrtm(a: np.ndarray, *args: object, **kwargs: object) -> np.ndarray:
        calls.append(a)
        if len(calls) == 1:
            return np.full_like(a, np.inf)
        return real_sqrtm(a)

    monkeypatch.setattr(linalg, "sqrtm", fake_sqrtm)
    sigma = np.diag([1.0, 0.0])
    value = metrics.frechet_distance([0, 0], sigma, [0, 0], sigma, eps=1e-6)
    assert len(calls) == 2
    np.testing.assert_allclose(calls[1], (sigma + 1e-6 * np.eye(2)) @ (sigma + 1e-6 * np.eye(2)))
    assert value == pytest.approx(0.0, abs=1e-5)


def test_frechet_large_imaginary_component_raises() -> None:
    with pytest.raises(ValueError, match="imaginary component"):
        metrics.frechet_distance([0.0, 0.0], np.eye(2), [0.0, 0.0], -np.eye(2))


@pytest.mark.parametrize(
    "args",
    [
        ([0, 0], np.eye(2), [0, 0, 0], np.eye(3)),
        ([0, 0], np.eye(3), [0, 0], np.eye(2)),
        ([np.nan, 0], np.eye(2), [0, 0], np.eye(2)),
        ([], np.eye(0), [], np.eye(0)),
    ],
)
def test_frechet_bad_input_raises(args: tuple) -> None:
    with pytest.raises(ValueError):
        metrics.frechet_distance(*args)


def test_fid_of_a_known_shift_in_z_units() -> None:
    true = _random_poses((30,))
    stats = PoseStats(mean=np.zeros(96, np.float32), std=np.full(96, 2.0, np.float32),
                      fill=np.zeros((52, 2), np.float32))  # fmt: skip
    pred = _shift_model_joints(true, (4.0, 0.0))  # 2 z-units on each of the 48 x dimensions
    assert metrics.fid(pred, true, stats=stats) == pytest.approx(48 * 2.0**2, rel=1e-4)


def test_fid_default_stats_and_unequal_lengths() -> None:
    true = _random_poses((200,), seed=0)
    pred = _random_poses((150,), seed=1)
    value = metrics.fid(pred, true)
    assert value > 0.0
    assert value == pytest.approx(metrics.fid(pred, true, stats=PoseStats.fit(true)))


def test_fid_needs_two_frames() -> None:
    with pytest.raises(PoseError, match="at least 2"):
        metrics.fid(_random_poses((1,)), _random_poses((10,)))


# ----------------------------------------------------------------------------- motion


def _linear_motion(frames: int, step: tuple[float, float]) -> np.ndarray:
    poses = np.zeros((frames, 52, 2))
    poses[:, MODEL] = np.arange(frames)[:, None, None] * np.asarray(step)
    poses[:, list(MASKED_JOINTS)[1:]] = 1000.0 * np.arange(frames)[:, None, None]  # ignored
    return poses


def test_speed_and_acceleration_units() -> None:
    poses = _linear_motion(6, (3.0, 4.0))  # 5 pose units per frame
    np.testing.assert_allclose(metrics.speed(poses), np.full(5, 75.0))  # per second at 15 fps
    np.testing.assert_allclose(metrics.speed(poses, fps=1), np.full(5, 5.0))
    np.testing.assert_allclose(metrics.acceleration(poses), np.zeros(4), atol=1e-9)
    quad = np.zeros((5, 52, 2))
    quad[:, MODEL, 0] = (np.arange(5) ** 2)[:, None]  # second difference 2 per frame²
    np.testing.assert_allclose(metrics.acceleration(quad), np.full(3, 2.0 * 15**2))


def test_motion_windows_are_differenced_within_each_window() -> None:
    windows = np.stack([_linear_motion(4, (3.0, 4.0)), _linear_motion(4, (0.0, 1.0)) + 500.0])
    np.testing.assert_allclose(metrics.speed(windows), [[75.0] * 3, [15.0] * 3])
    assert metrics.acceleration(windows).shape == (2, 2)


def test_w1_of_constant_speeds() -> None:
    moving = _linear_motion(10, (3.0, 4.0))
    still = np.zeros((12, 52, 2))
    assert metrics.w1_speed(moving, still) == pytest.approx(75.0)
    assert metrics.w1_speed(still, moving) == pytest.approx(75.0)
    assert metrics.w1_acceleration(moving, still) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("shape", [(1, 52, 2), (52, 2), (2, 3, 4, 52, 2)])
def test_motion_bad_shapes_raise(shape: tuple[int, ...]) -> None:
    with pytest.raises(PoseError):
        metrics.speed(np.zeros(shape))


def test_acceleration_needs_three_frames() -> None:
    with pytest.raises(PoseError, match="at least 3"):
        metrics.acceleration(np.zeros((2, 52, 2)))


# ----------------------------------------------------------------------------- modes


def test_assign_modes_nearest_center() -> None:
    centers = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    feats = np.array([[1.0, 1.0], [9.0, -1.0], [2.0, 7.0], [6.0, 0.0]])
    np.testing.assert_array_equal(metrics.assign_modes(feats, centers), [0, 1, 2, 1])
    assert metrics.assign_modes(feats.reshape(2, 2, 2), centers).shape == (2, 2)
    with pytest.raises(ValueError):
        metrics.assign_modes(np.zeros((3, 4)), centers)


def test_mode_f1_hand_computed() -> None:
    true = np.array([0, 0, 1, 1])
    pred = np.array([0, 1, 1, 1])
    # mode 0: P=1, R=1/2, F1=2/3; mode 1: P=2/3, R=1, F1=4/5; support 2 and 2.
    assert metrics.mode_f1(pred, true) == pytest.approx((2 / 3 + 4 / 5) / 2)
    assert metrics.mode_f1(true, true) == 1.0
    with pytest.raises(ValueError):
        metrics.mode_f1(pred[:3], true)
    with pytest.raises(ValueError):
        metrics.mode_f1(np.array([], dtype=int), np.array([], dtype=int))


# ----------------------------------------------------------------------------- continual

NAN = np.nan
R_PCK = np.array([[0.5, NAN, NAN], [0.4, 0.6, NAN], [0.3, 0.5, 0.7]])
R_FID = np.array([[100.0, NAN, NAN], [120.0, 80.0, NAN], [150.0, 70.0, 60.0]])


def test_average_final() -> None:
    assert metrics.average_final(R_PCK) == pytest.approx(0.5)
    assert metrics.average_final(R_FID) == pytest.approx(280.0 / 3)


def test_average_forgetting_higher_is_better() -> None:
    # speaker 0: best of (0.5, 0.4) = 0.5, final 0.3 → 0.2; speaker 1: 0.6 - 0.5 = 0.1.
    assert metrics.average_forgetting(R_PCK) == pytest.approx(0.15)


def test_average_forgetting_lower_is_better_and_backward_transfer() -> None:
    # speaker 0: 150 - min(100, 120) = 50; speaker 1: 70 - 80 = -10 (improved) → mean 20.
    assert metrics.average_forgetting(R_FID, higher_is_better=False) == pytest.approx(20.0)
    improved = np.array([[0.5, NAN], [0.7, 0.6]])
    assert metrics.average_forgetting(improved) == pytest.approx(-0.2)


def test_continual_ignores_unlearned_cells_and_single_experience() -> None:
    garbage = np.where(np.isnan(R_PCK), 99.0, R_PCK)
    assert metrics.average_forgetting(garbage) == pytest.approx(0.15)
    assert metrics.average_final(garbage) == pytest.approx(0.5)
    assert metrics.average_forgetting([[0.4]]) == 0.0
    assert metrics.average_final([[0.4]]) == pytest.approx(0.4)


def test_forgetting_curve() -> None:
    curve = metrics.forgetting_curve(R_PCK)
    expected = np.array([[100.0, NAN, NAN], [80.0, 100.0, NAN], [60.0, 500 / 6, 100.0]])
    np.testing.assert_allclose(curve, expected)
    curve = metrics.forgetting_curve(R_FID, higher_is_better=False)
    expected = np.array([[100.0, NAN, NAN], [250 / 3, 100.0, NAN], [200 / 3, 100.0, 100.0]])
    np.testing.assert_allclose(curve, expected)
    zeros = metrics.forgetting_curve(np.zeros((2, 2)))
    np.testing.assert_allclose(zeros, [[100.0, NAN], [100.0, 100.0]])


@pytest.mark.parametrize(
    "r",
    [np.zeros((2, 3)), np.zeros((0, 0)), np.zeros(3), np.array([[0.5, NAN], [NAN, 0.6]])],
)
def test_continual_bad_matrices_raise(r: np.ndarray) -> None:
    for fn in (metrics.average_final, metrics.average_forgetting, metrics.forgetting_curve):
        with pytest.raises(ValueError):
            fn(r)


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("fn", [metrics.pck, metrics.l1, metrics.evaluate_poses])
def test_pose_metrics_reject_bad_input(fn: Callable[..., object]) -> None:
    good = _random_poses((5,))
    with pytest.raises(PoseError, match="shape"):
        fn(np.zeros((5, 51, 2)), np.zeros((5, 51, 2)))
    with pytest.raises(PoseError, match="shape"):
        fn(good, good[:4])
    bad = good.copy()
    bad[2, 5, 1] = np.nan
    with pytest.raises(PoseError, match="NaN"):
        fn(bad, good)
    with pytest.raises(PoseError, match="empty"):
        fn(np.zeros((0, 52, 2)), np.zeros((0, 52, 2)))
    with pytest.raises(ValueError):  # PoseError is a ValueError
        fn(good, np.full_like(good, np.inf))


def test_evaluate_poses_needs_a_time_axis() -> None:
    with pytest.raises(PoseError):
        metrics.evaluate_poses(np.zeros((52, 2)), np.zeros((52, 2)))
    with pytest.raises(PoseError, match="at least 3"):
        metrics.evaluate_poses(np.zeros((2, 52, 2)), np.zeros((2, 52, 2)))


def test_pck_bad_alphas() -> None:
    x = _random_poses((3,))
    with pytest.raises(ValueError):
        metrics.pck(x, x, alphas=())
    with pytest.raises(ValueError):
        metrics.pck(x, x, alphas=(-0.1,))


# ----------------------------------------------------------------------------- beats (issue 11)

SR = 16_000
BEAT_HZ = 0.8  # the sinusoid's speed vanishes every 1 / (2 · 0.8) = 0.625 s
BEAT_FRAMES = 90  # 6 s at 15 fps


def _sinusoid(frames: int = BEAT_FRAMES, hz: float = BEAT_HZ) -> np.ndarray:
    """Arms swinging along x as 50·sin(2π·hz·t); the speed is 0 at t = (k + ½) / (2·hz)."""
    t = np.arange(frames) / 15.0
    poses = np.zeros((frames, 52, 2))
    poses[:, 1:7, 0] = 50.0 * np.sin(2 * np.pi * hz * t)[:, None]
    poses[:, 0] = (640.0, 360.0)  # absolute neck position: ignored
    return poses


def _speed_minima(frames: int = BEAT_FRAMES, hz: float = BEAT_HZ) -> np.ndarray:
    k = np.arange(int(2 * hz * frames / 15.0) + 1)
    times = (k + 0.5) / (2 * hz)
    return times[times < (frames - 1) / 15.0]


def _bursts(onsets: np.ndarray, kind: str, seconds: float = 6.0, seed: int = 0) -> np.ndarray:
    """Decaying noise or 440 Hz tone bursts starting at ``onsets`` (s), in digital silence."""
    rng = np.random.default_rng(seed)
    wave = np.zeros(int(seconds * SR))
    tt = np.arange(int(0.2 * SR)) / SR
    for t0 in onsets:
        start = int(round(t0 * SR))
        carrier = rng.normal(size=tt.size) if kind == "noise" else np.sin(2 * np.pi * 440 * tt)
        burst = 0.5 * carrier * np.exp(-tt / 0.03)
        wave[start : start + tt.size] += burst[: wave.size - start]
    return wave.astype(np.float32)


ONSETS = np.array([0.3137, 0.8021, 1.2555, 1.9003, 2.4468, 3.1049, 3.6, 4.41, 5.2])


def _features(wave: np.ndarray) -> np.ndarray:
    from personalize.data import audio_features

    return audio_features(wave, SR)


def test_beat_consistency_hand_computed() -> None:
    beats = np.array([0.5, 1.1, 2.0])
    assert metrics.beat_consistency(beats, beats) == 1.0
    # one audio beat 1 σ from its nearest motion beat, the other on one
    assert metrics.beat_consistency([1.0], [1.0, 1.3], sigma=0.3) == pytest.approx(
        (1.0 + np.exp(-0.5)) / 2
    )
    assert metrics.beat_consistency([1.0], [1.2], sigma=0.1) == pytest.approx(np.exp(-2.0))
    assert metrics.BC_SIGMA == 0.3
    assert metrics.beat_consistency([1.0], [1.3]) == pytest.approx(np.exp(-0.5))


def test_beat_consistency_averages_over_audio_beats() -> None:
    # BEAT's direction: each audio beat looks for its nearest motion beat, so a motion beat
    # far from any audio beat costs nothing, and an audio beat far from any motion beat does.
    assert metrics.beat_consistency([1.0, 5.0], [1.0]) == 1.0
    assert metrics.beat_consistency([1.0], [1.0, 5.0]) == pytest.approx(0.5)


def test_beat_consistency_empty_beats() -> None:
    assert metrics.beat_consistency([], [1.0, 2.0]) == 0.0
    assert np.isnan(metrics.beat_consistency([1.0], []))
    assert np.isnan(metrics.beat_consistency(np.zeros(0), np.zeros(0)))


@pytest.mark.parametrize(
    ("motion", "audio", "sigma"),
    [
        (np.zeros((2, 2)), [1.0], 0.3),
        ([1.0, np.nan], [1.0], 0.3),
        ([1.0], [np.inf], 0.3),
        (["a"], [1.0], 0.3),
        ([1.0], [1.0], 0.0),
        ([1.0], [1.0], -0.1),
        ([1.0], [1.0], float("nan")),
    ],
)
def test_beat_consistency_bad_input_raises(motion: object, audio: object, sigma: float) -> None:
    with pytest.raises(ValueError):
        metrics.beat_consistency(motion, audio, sigma=sigma)


def test_kinematic_beats_of_a_sinusoid() -> None:
    beats = metrics.kinematic_beats(_sinusoid())
    expected = _speed_minima()
    assert beats.shape == expected.shape
    np.testing.assert_allclose(beats, expected, atol=1.0 / 15)
    assert np.all(np.diff(beats) > 0)
    np.testing.assert_allclose(metrics.kinematic_beats(_sinusoid(), fps=30), beats / 2)


def test_kinematic_beats_use_the_chosen_joints_only() -> None:
    assert metrics.UPPER_BODY_JOINTS == (1, 2, 3, 4, 5, 6)
    poses = _sinusoid()
    poses[:, 10:52] = np.random.default_rng(0).normal(0.0, 30.0, size=(BEAT_FRAMES, 42, 2))
    poses[:, 7:10] = 1000.0 * np.arange(BEAT_FRAMES)[:, None, None]  # masked: ignored
    np.testing.assert_array_equal(
        metrics.kinematic_beats(poses), metrics.kinematic_beats(_sinusoid())
    )
    wrists = metrics.kinematic_beats(poses, joints=(3, 6))
    np.testing.assert_allclose(wrists, _speed_minima(), atol=1.0 / 15)


def test_kinematic_beats_of_still_or_short_motion_are_empty() -> None:
    assert metrics.kinematic_beats(np.zeros((30, 52, 2))).size == 0
    linear = _linear_motion(30, (3.0, 4.0))  # constant speed: no strict minimum
    assert metrics.kinematic_beats(linear).size == 0
    assert metrics.kinematic_beats(_sinusoid()[:2]).size == 0


def test_kinematic_beats_bad_input_raises() -> None:
    with pytest.raises(PoseError, match="one sequence"):
        metrics.kinematic_beats(np.zeros((2, 30, 52, 2)))
    with pytest.raises(PoseError):
        metrics.kinematic_beats(np.zeros((1, 52, 2)))
    bad = _sinusoid()
    bad[4, 2, 0] = np.nan
    with pytest.raises(PoseError, match="NaN"):
        metrics.kinematic_beats(bad)
    for joints in [(0, 1), (1, 52), (), (1.5,)]:
        with pytest.raises(ValueError):
            metrics.kinematic_beats(_sinusoid(), joints=joints)
    with pytest.raises(ValueError):
        metrics.kinematic_beats(_sinusoid(), fps=0)


@pytest.mark.parametrize("kind", ["noise", "tone"])
def test_audio_onsets_of_bursts(kind: str) -> None:
    onsets = metrics.audio_onsets(_features(_bursts(ONSETS, kind)))
    # one onset per burst, each within 20 ms (the 80 dB floor keeps the tone's decay into
    # digital silence from adding onsets)
    assert onsets.shape == ONSETS.shape
    np.testing.assert_allclose(onsets, ONSETS, atol=0.02)
    assert np.all(np.diff(onsets) > 0)


def test_audio_onsets_of_silence_and_bad_features() -> None:
    from personalize.errors import AudioError

    assert metrics.audio_onsets(np.full((400, 64), np.log(1e-6))).size == 0
    assert metrics.audio_onsets(np.zeros((1, 64))).size == 0
    feats = _features(_bursts(ONSETS[:3], "noise", seconds=2.0))
    for bad in [feats[:, :63], feats[None], np.zeros((0, 64))]:
        with pytest.raises(AudioError):
            metrics.audio_onsets(bad)
    nan = feats.copy()
    nan[10, 3] = np.nan
    with pytest.raises(AudioError, match="NaN"):
        metrics.audio_onsets(nan)
    with pytest.raises(ValueError):
        metrics.audio_onsets(feats, audio_fps=-100.0)


@pytest.fixture(scope="module")
def on_beat_features() -> np.ndarray:
    """Noise bursts on the speed minima of :func:`_sinusoid`."""
    return _features(_bursts(_speed_minima(), "noise"))


def test_beat_consistency_poses_of_aligned_and_shifted_audio(on_beat_features: np.ndarray) -> None:
    poses = _sinusoid()
    aligned = metrics.beat_consistency_poses(poses, on_beat_features)
    assert aligned > 0.99  # every onset within a pose frame of a motion beat
    motion = metrics.kinematic_beats(poses)
    audio = metrics.audio_onsets(on_beat_features)
    assert aligned == pytest.approx(metrics.beat_consistency(motion, audio))
    # bursts half a beat period (0.3125 s) late: each is ~0.31 s from the nearest beat
    late = _features(_bursts(_speed_minima() + 0.3125, "noise"))
    shifted = metrics.beat_consistency_poses(poses, late)
    assert shifted < 0.7
    assert shifted == pytest.approx(np.exp(-(0.3125**2) / (2 * 0.3**2)), abs=0.08)
    assert metrics.beat_consistency_poses(np.zeros((BEAT_FRAMES, 52, 2)), late) == 0.0


def test_beat_consistency_poses_pools_audio_beats_over_windows(
    on_beat_features: np.ndarray,
) -> None:
    poses = _sinusoid()
    sparse = _features(_bursts(_speed_minima()[:2] + 0.3125, "noise"))[: len(on_beat_features)]
    n_dense = metrics.audio_onsets(on_beat_features).size
    n_sparse = metrics.audio_onsets(sparse).size
    assert n_sparse == 2 and n_dense > n_sparse
    dense_bc = metrics.beat_consistency_poses(poses, on_beat_features)
    sparse_bc = metrics.beat_consistency_poses(poses, sparse)
    pooled = metrics.beat_consistency_poses(
        np.stack([poses, poses]), np.stack([on_beat_features, sparse])
    )
    expected = (dense_bc * n_dense + sparse_bc * n_sparse) / (n_dense + n_sparse)
    assert pooled == pytest.approx(expected)
    silent = np.full_like(on_beat_features, np.log(1e-6))
    assert np.isnan(metrics.beat_consistency_poses(poses, silent))


def test_beat_consistency_poses_bad_input_raises(on_beat_features: np.ndarray) -> None:
    from personalize.errors import AudioError

    poses = _sinusoid()
    with pytest.raises(AudioError, match="same N"):
        metrics.beat_consistency_poses(np.stack([poses, poses]), on_beat_features[None])
    with pytest.raises(AudioError):
        metrics.beat_consistency_poses(poses, on_beat_features[None])
    with pytest.raises(PoseError):
        metrics.beat_consistency_poses(poses[:, :51], on_beat_features)
    with pytest.raises(ValueError):
        metrics.beat_consistency_poses(poses, on_beat_features, sigma=0)


# ----------------------------------------------------------------------------- diversity


def test_diversity_ratio_of_scaled_and_constant_copies() -> None:
    true = _random_poses((3, 20), seed=1)
    assert metrics.diversity_ratio(true, true) == pytest.approx(1.0)
    assert metrics.diversity_ratio(0.5 * true, true) == pytest.approx(0.5)
    shifted = true.copy()
    shifted[..., 0, :] += 300.0  # the absolute neck position does not matter
    assert metrics.diversity_ratio(2.0 * shifted, true) == pytest.approx(2.0)
    held = np.broadcast_to(true[0, 0], true.shape)
    assert metrics.diversity_ratio(held, true) == 0.0
    assert metrics.diversity_ratio(true[0], true) > 0  # frame counts may differ


def test_diversity_ratio_hand_computed_joints() -> None:
    true = np.zeros((4, 52, 2))
    true[:, 3, 0] = [0.0, 2.0, 0.0, 2.0]  # std 1 along x of joint 3, 0 elsewhere
    pred = np.zeros((4, 52, 2))
    pred[:, 3, 1] = [0.0, 6.0, 0.0, 6.0]  # std 3 along y of joint 3
    # means over (joint 3, joint 6) × (x, y): 3/4 over 1/4
    assert metrics.diversity_ratio(pred, true, joints=(3, 6)) == pytest.approx(3.0)
    assert metrics.diversity_ratio(pred, true) == pytest.approx(3.0)  # same over 4 joints


def test_diversity_ratio_bad_input_raises() -> None:
    true = _random_poses((10,))
    with pytest.raises(PoseError, match="no spread"):
        metrics.diversity_ratio(true, np.broadcast_to(true[0], true.shape))
    with pytest.raises(PoseError, match="no spread"):
        metrics.diversity_ratio(true, true[:1])
    bad = true.copy()
    bad[3, 2, 0] = np.nan
    with pytest.raises(PoseError, match="NaN"):
        metrics.diversity_ratio(bad, true)
    with pytest.raises(PoseError):
        metrics.diversity_ratio(np.zeros((10, 51, 2)), true)
    with pytest.raises(ValueError):
        metrics.diversity_ratio(true, true, joints=(0, 3))


def test_grounding_gap() -> None:
    assert metrics.grounding_gap(0.6, 0.4) == pytest.approx(0.2)
    assert metrics.grounding_gap(0.5, 0.5) == 0.0  # a model that ignores speech
    assert metrics.grounding_gap(np.float32(0.25), 0.5) == pytest.approx(-0.25)
    assert np.isnan(metrics.grounding_gap(float("nan"), 0.5))
    for bad in [("a", 0.5), (np.array([0.1, 0.2]), 0.5), (0.5, float("inf")), (True, 0.5)]:
        with pytest.raises(ValueError):
            metrics.grounding_gap(*bad)
