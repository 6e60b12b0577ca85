"""How generate_sequence cross-fades its half-overlapping windows (personalize.inference)."""

import numpy as np
import pytest
import torch

from personalize.data.experience import WINDOW, audio_span
from personalize.data.poses import PoseStats
from personalize.errors import ConfigError
from personalize.inference import (
    CROSSFADE_BLEND,
    CROSSFADE_FLOOR,
    crossfade_weights,
    generate_sequence,
    generate_windows,
)
from personalize.model import GestureModel, preset_config


def test_a_blend_of_the_whole_overlap_is_the_triangle():
    triangle = crossfade_weights(WINDOW, WINDOW // 2, None)[:, 0]
    assert triangle[0] == pytest.approx(1 / 32) and triangle[31] == triangle[32] == 1.0
    np.testing.assert_array_equal(crossfade_weights(WINDOW, WINDOW // 2, 32)[:, 0], triangle)


def test_weights_by_hand_for_a_small_window():
    # 8 frames every 4: the 4 shared frames hand over in their middle 2 frames.
    w = crossfade_weights(8, 4, 2)[:, 0]
    f = CROSSFADE_FLOOR
    np.testing.assert_allclose(w, [f, 0.5, 1.0, 1.0, 1.0, 1.0, 0.5, f])


def test_each_frame_outside_the_blends_comes_from_one_window():
    torch.manual_seed(0)
    model = GestureModel(preset_config("cpu")).eval()
    stats = PoseStats.fit(np.random.default_rng(0).normal(scale=30, size=(50, 52, 2)))
    features = np.random.default_rng(1).normal(size=(1100, 64)).astype(np.float32)  # 165 frames
    poses = generate_sequence(model, stats, features, 0)
    z = stats.encode(poses)
    starts = [0, 32, 64, 96, 128]
    audio = np.stack([audio_span(features, s, WINDOW) for s in starts])
    windows = generate_windows(model, audio, 0)
    half = CROSSFADE_BLEND // 2
    for k, s in enumerate(starts[1:-1], start=1):  # the middle of window k: itself alone
        own = slice(s + 16 + half, s + 48 - half)
        np.testing.assert_allclose(z[own], windows[k][16 + half : 48 - half], atol=1e-4)
    # at a seam, the mean of the two windows (equal weights at the seam's centre pair)
    seam = 32 + 16  # window 0 ends its own frames, window 1 starts its own
    blended = (windows[0][seam - 1] * (half + 1) / 8 + windows[1][seam - 1 - 32] * half / 8) / (
        (2 * half + 1) / 8
    )
    np.testing.assert_allclose(z[seam - 1], blended, atol=1e-4)


@pytest.mark.parametrize("blend", [0, 31, 33, 2.0, True])
def test_a_blend_that_does_not_fit_is_refused(blend):
    with pytest.raises(ConfigError, match="does not fit"):
        crossfade_weights(WINDOW, WINDOW // 2, blend)
