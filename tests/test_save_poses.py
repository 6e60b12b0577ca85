"""personalize.data.save_poses_file: the writer that load_poses_file reads back exactly."""

from __future__ import annotations

import numpy as np
import pytest

from personalize.data import load_poses_file, save_poses_file
from personalize.data.poses import as_flat
from personalize.errors import DataError, PoseError


def poses(frames: int = 30) -> np.ndarray:
    return np.random.default_rng(0).normal(0, 50, (frames, 52, 2)).astype(np.float32)


def test_round_trip_is_exact_and_keeps_the_keys_generate_writes(tmp_path):
    path = tmp_path / "out" / "maher.npz"  # the parent folder is created
    assert save_poses_file(path, poses(), speaker="maher") == path
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == ["fps", "poses", "speaker"]
        assert z["poses"].dtype == np.float32 and z["fps"].dtype == np.int64
        assert int(z["fps"]) == 15 and str(z["speaker"]) == "maher"
    loaded = load_poses_file(path)
    assert loaded.dtype == np.float32
    np.testing.assert_array_equal(loaded, poses())
    assert not list(path.parent.glob(".*.tmp"))  # the temporary file was renamed into place


def test_flat_layout_other_rates_and_no_speaker(tmp_path):
    path = save_poses_file(tmp_path / "flat.npz", as_flat(poses()))
    with np.load(path) as z:
        assert sorted(z.files) == ["fps", "poses"] and z["poses"].shape == (30, 52, 2)
    np.testing.assert_array_equal(load_poses_file(path), poses())
    slow = save_poses_file(tmp_path / "slow.npz", poses(), fps=7.5)
    with np.load(slow) as z:
        assert float(z["fps"]) == 7.5
    assert len(load_poses_file(slow)) == 60  # resampled to 15 fps on reading


@pytest.mark.parametrize(
    ("name", "data", "fps", "error", "match"),
    [
        ("x.npy", poses(), 15, DataError, ".npz"),
        ("x.npz", poses(), 0, DataError, "fps"),
        ("x.npz", poses()[:0], 15, PoseError, "T >= 1"),
        ("x.npz", np.zeros((4, 3)), 15, PoseError, "shape"),
        ("x.npz", np.full((4, 52, 2), np.nan), 15, PoseError, "NaN"),
    ],
)
def test_refuses_what_the_loader_would_refuse(tmp_path, name, data, fps, error, match):
    with pytest.raises(error, match=match):
        save_poses_file(tmp_path / name, data, fps)
    assert not (tmp_path / name).exists()
