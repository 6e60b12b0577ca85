"""The mode sampling of bench/bench_sampling.py (issue 11's inference-time experiment)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sampling():
    sys.path.insert(0, str(ROOT / "bench"))
    import bench_sampling

    return bench_sampling


def test_a_cold_draw_is_the_argmax_and_each_segment_holds_one_mode(sampling):
    logits = torch.randn(3, 8, 64, generator=torch.Generator().manual_seed(0))
    rng = torch.Generator().manual_seed(1)
    cold = sampling.sampled_mode_weights(logits * 1e4, 1.0, 16, 1, rng)
    assert torch.equal(cold.argmax(dim=1), logits.argmax(dim=1))  # softmax → one-hot of argmax
    hot = sampling.sampled_mode_weights(torch.zeros(3, 8, 64), 1.0, 16, 1, rng)
    chosen = hot.argmax(dim=1).view(3, 4, 16)
    assert torch.equal(chosen, chosen[:, :, :1].expand_as(chosen))  # one draw per segment
    assert len(torch.unique(chosen[:, :, 0])) > 1  # uniform logits: different modes drawn
    smooth = sampling.sampled_mode_weights(torch.zeros(3, 8, 64), 1.0, 16, 5, rng)
    assert torch.allclose(smooth.sum(dim=1), torch.ones(3, 64))


def test_sampling_follows_the_softmax(sampling):
    logits = torch.log(torch.tensor([0.7, 0.2, 0.1]))[None, :, None].expand(1, 3, 20000)
    rng = torch.Generator().manual_seed(0)
    drawn = sampling.sampled_mode_weights(logits, 1.0, 1, 1, rng).argmax(dim=1)
    share = torch.bincount(drawn.flatten(), minlength=3) / drawn.numel()
    assert torch.allclose(share, torch.tensor([0.7, 0.2, 0.1]), atol=0.01)
    colder = sampling.sampled_mode_weights(logits, 0.5, 1, 1, rng).argmax(dim=1)
    assert (colder == 0).float().mean() > 0.85  # tau 0.5 squares the odds: 0.49 / 0.54 ≈ 0.91


def test_the_mixture_is_restored_after_the_block(sampling):
    from personalize.model.generator import Generator

    original = Generator.mixture_weights
    with sampling.mode_sampling(1.0, 16, 0):
        assert Generator.mixture_weights is not original
    assert Generator.mixture_weights is original


def test_a_malformed_variant_is_refused_before_anything_runs(sampling):
    assert sampling.parse_variant("mode:0.5:16") == ("mode", (0.5, 16.0))
    assert sampling.parse_variant("argmax") == ("argmax", ())
    for bad in ("modes:1:16", "mode:1", "style:x", "argmax:1"):
        with pytest.raises(SystemExit, match="unknown variant"):
            sampling.parse_variant(bad)


def test_motion_gain_scales_each_window_about_its_own_mean(sampling):
    import numpy as np

    from personalize import evaluation

    original = evaluation.generate_for_windows
    poses = np.random.default_rng(0).normal(size=(3, 64, 52, 2))
    evaluation.generate_for_windows = lambda *args, **kwargs: poses
    try:
        with sampling.motion_gain(1.5):
            scaled = evaluation.generate_for_windows()
        assert evaluation.generate_for_windows() is poses  # restored after the block
    finally:
        evaluation.generate_for_windows = original
    mean = poses.mean(axis=1, keepdims=True)
    np.testing.assert_allclose(scaled.mean(axis=1, keepdims=True), mean)
    np.testing.assert_allclose(scaled - mean, 1.5 * (poses - mean))
    assert sampling.parse_variant("gain:1.2") == ("gain", (1.2,))


def test_motion_matching_and_composed_variants_patch_and_restore_generation(sampling, tiny_corpus):
    from personalize import evaluation

    assert sampling.parse_variant("match:10") == ("match", (10.0,))
    with pytest.raises(SystemExit, match="unknown variant"):
        sampling.parse_variant("match")
    original = evaluation.generate_for_windows

    class FakeAgent:  # the harness asks the agent only for each speaker's style row
        def _row(self, name):
            return {"oliver": 3}[name]

    train = tiny_corpus.targets[0].train
    with sampling.variant_context(FakeAgent(), "gain:1.2+match:8", 0, {"oliver": train}):
        assert evaluation.generate_for_windows is not original
    assert evaluation.generate_for_windows is original
