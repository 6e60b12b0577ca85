"""Every loader and parser is total: on any input it returns a valid result or raises the
project's documented error (a :class:`~personalize.errors.PersonalizeError`), never a stray
ZeroDivision/Overflow/Memory/Index/Type error and never a giant allocation (issue 15).

Property tests with Hypothesis, derandomized (the same examples every run) and without an
example database, so CI is deterministic; each property is bounded in examples and time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from personalize.data.experience import Experience
from personalize.data.openpose import load_openpose
from personalize.data.poses import NUM_JOINTS, check_finite, normalize
from personalize.data.speaker_dir import MAX_POSE_FRAMES, load_poses_file, resample_poses
from personalize.errors import PersonalizeError
from personalize.model.config import ModelConfig

BOUNDED = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
any_shape = hnp.array_shapes(min_dims=0, max_dims=4, max_side=5)
joint_shape = st.tuples(st.integers(0, 6), st.just(NUM_JOINTS), st.just(2))
pose_arrays = st.one_of(
    hnp.arrays(np.float64, any_shape, elements=any_float),
    hnp.arrays(np.float64, joint_shape, elements=any_float),
)
rates = st.one_of(any_float, st.just(1e-300), st.just(1e300), st.integers(-3, 3))


def total(call):
    """Run ``call``; a PersonalizeError is an accepted answer, anything else fails the test."""
    try:
        return call()
    except PersonalizeError:
        return None


@BOUNDED
@given(pose_arrays, rates, rates)
def test_resample_poses_is_total_and_bounded(poses, fps, target):
    out = total(lambda: resample_poses(poses, fps, target))
    if out is not None:
        assert out.ndim == 3 and out.shape[1:] == (NUM_JOINTS, 2)
        assert len(out) <= MAX_POSE_FRAMES


@BOUNDED
@given(pose_arrays)
def test_pose_checks_are_total(poses):
    total(lambda: check_finite(poses))
    out = total(lambda: normalize(poses))
    if out is not None:
        assert np.isfinite(out).all()


@BOUNDED
@given(
    st.one_of(
        pose_arrays,
        hnp.arrays(np.int64, st.sampled_from([(3, 104), (2, 52, 2)])),
        hnp.arrays(np.bool_, (3, 104)),
    ),
    st.one_of(st.none(), rates),
    st.booleans(),
)
def test_load_poses_file_is_total(tmp_path_factory, poses, fps, archive):
    folder = tmp_path_factory.mktemp("poses")
    path = folder / ("clip.npz" if archive else "clip.npy")
    if archive:
        np.savez(path, poses=poses, **({} if fps is None else {"fps": np.asarray(fps)}))
        out = total(lambda: load_poses_file(path))
    else:
        np.save(path, poses)
        out = total(lambda: load_poses_file(path, fps=fps))
    if out is not None:
        assert out.dtype == np.float32 and out.shape[1:] == (NUM_JOINTS, 2) and len(out) > 0
        assert np.isfinite(out).all()


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=3)),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=20,
)
keypoints = st.one_of(
    json_values,
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), max_size=80),
    st.lists(st.floats(0, 500, width=32), min_size=75, max_size=75),
)
person = st.fixed_dictionaries(
    {"pose_keypoints_2d": keypoints},
    optional={"hand_left_keypoints_2d": keypoints, "hand_right_keypoints_2d": keypoints},
)
frames = st.one_of(
    json_values, st.fixed_dictionaries({"people": st.lists(person | json_values, max_size=2)})
)


@BOUNDED
@given(st.lists(frames, min_size=1, max_size=3))
def test_load_openpose_is_total(tmp_path_factory, docs):
    folder = tmp_path_factory.mktemp("openpose")
    for i, doc in enumerate(docs):
        (folder / f"clip_{i:012d}_keypoints.json").write_text(json.dumps(doc))
    out = total(lambda: load_openpose(folder))
    if out is not None:
        assert out.shape == (len(docs), NUM_JOINTS, 2) and np.isfinite(out).all()


def test_deeply_nested_openpose_json_is_refused(tmp_path):
    (tmp_path / "f_000000000000_keypoints.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(PersonalizeError, match="nested too deeply"):
        load_openpose(tmp_path)


def _experience(frames: int) -> Experience:
    rng = np.random.default_rng(0)
    audio = rng.normal(size=(round(frames * 100 / 15), 64)).astype(np.float32)
    poses = rng.normal(scale=50, size=(frames, NUM_JOINTS, 2)).astype(np.float32)
    return Experience.from_arrays("spk", audio, poses)


EXPERIENCE = _experience(200)


@BOUNDED
@given(
    st.one_of(st.integers(-3, 300), st.floats(), st.booleans()),
    st.one_of(st.integers(-3, 80), st.floats()),
    st.one_of(any_float, st.integers(-2, 5)),
    st.one_of(st.integers(-5, 2**70), st.floats()),
)
def test_experience_windows_and_subset_are_total(length, hop, minutes, seed):
    windows = total(lambda: EXPERIENCE.windows(length, hop))
    if windows is not None:
        assert windows.poses.shape[1] == length
    sub = total(lambda: EXPERIENCE.subset(minutes, seed=seed, length=length))
    if sub is not None:
        assert 0 < sub.num_frames <= EXPERIENCE.num_frames


@pytest.mark.parametrize("scale", [1e30, 1e9])
def test_poses_far_outside_pose_units_are_refused(scale):
    rng = np.random.default_rng(0)
    with pytest.raises(PersonalizeError, match="pose units"):
        Experience.from_arrays(
            "spk",
            rng.normal(size=(100, 64)).astype(np.float32),
            (rng.normal(size=(15, NUM_JOINTS, 2)) * scale).astype(np.float32),
        )


def test_overflowing_audio_features_are_refused():
    with pytest.raises(PersonalizeError, match="audio features reach"):
        Experience.from_arrays(
            "spk", np.full((100, 64), 1e20, np.float32), np.zeros((15, NUM_JOINTS, 2), np.float32)
        )


@pytest.mark.parametrize(
    "field, value",
    [("num_speakers", 10**10), ("num_speakers", -1), ("hidden", 10**6), ("hidden", 0),
     ("audio_channels", [64] * 100), ("unet_levels", 50), ("num_modes", 0)],
)  # fmt: skip
def test_model_config_sizes_are_bounded_before_allocation(field, value):
    with pytest.raises(ValueError, match=field):
        ModelConfig(**{field: value})


@BOUNDED
@given(json_values)
def test_model_config_from_any_json_is_valid_or_refused(doc):
    try:
        config = ModelConfig.model_validate_json(json.dumps(doc))
    except ValueError:
        return
    assert config.num_speakers >= 1 and config.hidden >= 1


def test_a_path_that_is_a_file_is_named_as_such(tmp_path):
    target = tmp_path / "poses.npz"
    target.mkdir()
    with pytest.raises(PersonalizeError, match="a folder, not a file"):
        load_poses_file(target)


def test_property_tests_see_the_boundary_cases():
    # The bounds the properties above rely on, asserted directly.
    tiny_fps = np.zeros((10, NUM_JOINTS, 2), np.float32)
    with pytest.raises(PersonalizeError, match="frames"):
        resample_poses(tiny_fps, 1e-9)
    assert Path(__file__).exists()


@pytest.mark.parametrize("value", [np.float64("nan"), np.full((2, 0, 3), np.inf)[..., :0]])
def test_check_finite_on_scalars_and_empty_arrays(value):
    if np.isfinite(value).all():
        check_finite(value)
    else:
        with pytest.raises(PersonalizeError, match="NaN/inf"):
            check_finite(value)


# ------------------------------------------------------------ audio, speaker folders, storage

waveforms = st.one_of(
    hnp.arrays(np.float64, st.integers(0, 4000), elements=any_float),
    hnp.arrays(np.float32, st.tuples(st.integers(0, 3000), st.integers(1, 3)),
               elements=st.floats(-1, 1, width=32)),
    hnp.arrays(np.int16, st.integers(0, 3000)),
)  # fmt: skip
sample_rates = st.one_of(st.none(), st.integers(-10, 200_000), st.floats(), st.booleans())


@BOUNDED
@given(waveforms, sample_rates)
def test_audio_features_are_total(wave, rate):
    from personalize.data.audio import audio_features

    out = total(lambda: audio_features(wave, rate))
    if out is not None:
        assert out.ndim == 2 and out.shape[1] == 64 and np.isfinite(out).all()


@BOUNDED
@given(
    st.lists(st.tuples(st.sampled_from(["a", "b"]), st.sampled_from([".wav", ".npz", ".npy"]),
                       st.binary(max_size=200)), max_size=4)
)  # fmt: skip
def test_speaker_folder_of_any_bytes_is_loaded_or_refused(tmp_path_factory, files):
    from personalize.data.speaker_dir import load_speaker_dir

    folder = tmp_path_factory.mktemp("speaker")
    for stem, suffix, data in files:
        (folder / f"{stem}{suffix}").write_bytes(data)
    total(lambda: load_speaker_dir(folder, speaker="s"))


def _agent_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("agent")
    (root / "blobs").mkdir()
    return root


@BOUNDED
@given(st.one_of(st.binary(max_size=300), json_values.map(lambda v: json.dumps(v).encode())))
def test_manifest_of_any_bytes_is_read_or_refused(tmp_path_factory, data):
    from personalize.storage import read_manifest

    root = _agent_dir(tmp_path_factory)
    (root / "manifest.json").write_bytes(data)
    total(lambda: read_manifest(root))


@BOUNDED
@given(json_values)
def test_registry_from_any_json_is_valid_or_refused(doc):
    from pydantic import ValidationError

    from personalize.registry import Registry

    try:
        registry = Registry.model_validate_json(json.dumps(doc))
    except (ValidationError, PersonalizeError):
        return
    assert len(set(registry.names())) == len(registry.names())
