"""Input augmentation (personalize.augment): audio masks, time stretches and random crops, and
how the loop applies them."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch

from personalize.augment import (
    AudioMasking,
    AudioMaskingConfig,
    RandomCrop,
    TimeStretch,
    crop,
    mask_keep,
    stretch,
)
from personalize.batching import WindowBank, merge_batches
from personalize.data.experience import audio_span
from personalize.errors import ConfigError
from personalize.training import GanLoop, LoopConfig, LoopPlugin, pretrain


def _runs(row: torch.Tensor) -> list[int]:
    """Lengths of the runs of True in a 1-D bool tensor."""
    runs, n = [], 0
    for value in row.tolist() + [False]:
        if value:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    return runs


def test_masks_are_whole_columns_and_rows_within_their_bounds():
    config = AudioMaskingConfig(time_masks=1, time_width=5, freq_masks=1, freq_width=3)
    keep = mask_keep((200, 40, 16), config, torch.Generator().manual_seed(0))
    assert keep.shape == (200, 40, 16) and keep.dtype == torch.bool
    for window in keep:
        masked_frames = ~window.any(dim=1)  # time mask: every mel bin of those frames
        masked_bins = ~window.any(dim=0)  # frequency mask: every frame of those bins
        assert all(n <= 5 for n in _runs(masked_frames))
        assert all(n <= 3 for n in _runs(masked_bins))
        # nothing else is masked: outside the masked frames and bins every entry is kept
        assert window[~masked_frames][:, ~masked_bins].all()
    widths = (~keep.any(dim=2)).sum(dim=1)
    assert set(widths.tolist()) == set(range(6))  # every width 0..5 is drawn
    assert (~keep.any(dim=1)).sum(dim=1).max() == 3


def test_masks_are_seeded_and_zero_bounds_mask_nothing():
    config = AudioMaskingConfig()
    a = mask_keep((4, 427, 64), config, torch.Generator().manual_seed(3))
    b = mask_keep((4, 427, 64), config, torch.Generator().manual_seed(3))
    c = mask_keep((4, 427, 64), config, torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and not torch.equal(a, c)
    none = AudioMaskingConfig(time_masks=0, freq_width=0)
    assert mask_keep((4, 427, 64), none, torch.Generator()).all()


@pytest.mark.parametrize("bad", [{"time_masks": -1}, {"freq_width": 65}, {"seed": -1}])
def test_bad_bounds_are_refused_by_name(bad):
    with pytest.raises(ConfigError, match=next(iter(bad))):
        AudioMasking(**bad)


@pytest.fixture(scope="module")
def fresh(tiny_corpus):
    exp = tiny_corpus.source.train.subset(minutes=1, seed=0)
    result = pretrain(exp, iterations=0, batch_size=8, seed=0, device="cpu")
    bank = WindowBank(exp.windows(), result.stats, 0, result.model.mode_centers.numpy())
    return result.model, bank


class _Seen(LoopPlugin):
    """Records the batches each step receives, and the drawn ones (before masking)."""

    def __init__(self):
        self.stepped: list = []

    def before_d_step(self, loop):
        self.stepped.append(loop.batch)

    def before_g_step(self, loop):
        self.stepped.append(loop.batch)


def test_the_loop_steps_on_the_masked_batch_and_leaves_the_drawn_one_alone(fresh):
    model, bank = fresh
    drawn = []

    def batch_fn(loop):
        batch = bank.sample(8, loop.sampler)
        drawn.append((batch, batch.audio.clone()))
        return batch

    seen = _Seen()
    masking = AudioMasking(time_width=40, freq_width=16, seed=1)
    GanLoop(model, LoopConfig(iterations=6, batch_size=8), batch_fn,
            plugins=[masking, seen]).train()  # fmt: skip
    assert len(seen.stepped) == len(drawn) == 6
    fill = model.generator.audio_mean
    for (original, before), stepped in zip(drawn, seen.stepped, strict=True):
        assert torch.equal(original.audio, before)  # the drawn batch is not changed in place
        assert torch.equal(stepped.target, original.target)
        assert torch.equal(stepped.modes, original.modes)
        changed = stepped.audio != original.audio
        assert changed.any()
        assert torch.equal(stepped.audio[changed], fill.expand_as(stepped.audio)[changed])


def test_masking_leaves_the_loops_own_draws_as_they_were(fresh):
    model, bank = fresh

    def draws(plugins):
        sampled = []

        def batch_fn(loop):
            batch = bank.sample(8, loop.sampler)
            sampled.append(batch.target.clone())
            return batch

        loop = GanLoop(copy.deepcopy(model), LoopConfig(iterations=6, batch_size=8), batch_fn,
                       plugins=plugins)  # fmt: skip
        loop.train()
        return sampled, [h["d_step"] for h in loop.history]

    plain, kinds = draws([])
    masked, masked_kinds = draws([AudioMasking()])
    assert kinds == masked_kinds
    assert all(torch.equal(a, b) for a, b in zip(plain, masked, strict=True))


def test_cached_audio_features_are_refused(fresh):
    model, bank = fresh
    batch = bank.sample(4, torch.Generator().manual_seed(0))
    cached = replace(batch, audio_features=torch.zeros(4, 8, 64))
    loop = GanLoop(model, LoopConfig(iterations=1, batch_size=4), lambda loop: cached)
    with pytest.raises(ConfigError, match="cached audio-encoder features"):
        AudioMasking().transform_batch(loop, cached)


@pytest.mark.parametrize("strategy", ["adapter", "cdiffgan"])  # its own check / the shared one
def test_strategies_leave_features_uncached_for_a_plugin_that_masks(
    tiny_agent, tiny_corpus, strategy
):
    """A strategy that freezes the encoder caches its features unless a plugin reads raw audio."""
    target = tiny_corpus.targets[0]
    subset = target.train.subset(minutes=1, seed=0)

    class _Kind(LoopPlugin):
        def __init__(self):
            self.cached: list[bool] = []

        def before_g_step(self, loop):
            self.cached.append(loop.batch.audio_features is not None)

    plain, masked = _Kind(), _Kind()
    twin = copy.deepcopy(tiny_agent)
    tiny_agent.learn_speaker(target.name, subset, strategy=strategy, seed=0, holdout=0.0,
                             iterations=6, plugins=[plain])  # fmt: skip
    twin.learn_speaker(target.name, subset, strategy=strategy, seed=0, holdout=0.0,
                       iterations=6, plugins=[AudioMasking(), masked])  # fmt: skip
    assert plain.cached and all(plain.cached)
    assert masked.cached and not any(masked.cached)
    a = tiny_agent.generate(features=target.test.clips[0].audio, speaker=target.name)
    b = twin.generate(features=target.test.clips[0].audio, speaker=target.name)
    assert a.shape == b.shape and not np.allclose(a, b)  # the masks changed what was learned


def test_one_instance_gives_every_training_run_the_same_masks(fresh):
    model, bank = fresh
    masking = AudioMasking(seed=5)

    def masked_audio():
        seen = _Seen()
        draw = lambda loop: bank.sample(8, loop.sampler)  # noqa: E731
        loop = GanLoop(copy.deepcopy(model), LoopConfig(iterations=4, batch_size=8), draw,
                       plugins=[masking, seen])  # fmt: skip
        loop.train()
        return [b.audio for b in seen.stepped]

    first, second = masked_audio(), masked_audio()
    assert all(torch.equal(a, b) for a, b in zip(first, second, strict=True))


def test_stretch_by_hand():
    x = torch.arange(8.0).view(1, 8)
    one, zero = torch.tensor([1.0]), torch.tensor([0.0])
    assert torch.equal(stretch(x, zero, one), x)
    # rate 2 from the start: output frame i shows window time (i + 0.5) / 16, i.e. input
    # position (i + 0.5) / 2 - 0.5 (clamped at 0): 0, 0.25, 0.75, 1.25, ...
    halves = torch.tensor([[0.0, 0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.25]])
    assert torch.allclose(stretch(x, zero, torch.tensor([2.0])), halves)
    labels = torch.tensor([[0, 0, 1, 1, 2, 2, 3, 3]])
    # the second half, slowed twice: nearest labels of positions 3.75, 4.25, ... 7.25
    assert stretch(labels, torch.tensor([0.5]), torch.tensor([2.0]), nearest=True).tolist() == [
        [2, 2, 2, 2, 3, 3, 3, 3]
    ]
    # (B, T, C): every channel alike
    many = torch.stack([x[0], 10 * x[0]], dim=-1)[None]
    out = stretch(many, zero, torch.tensor([2.0]))
    assert torch.allclose(out[..., 1], 10 * out[..., 0])


def test_stretch_keeps_streams_of_different_frame_rates_aligned():
    """Audio (100 frames/s) and poses (15 frames/s) of one window stretched with the same start
    and rate still show the same moment: a stream holding its own frame times gives back, at
    every output frame, the time that frame now shows."""
    start, rate = torch.tensor([0.1, 0.0]), torch.tensor([1.2, 1.5])
    for t in (427, 64):
        times = ((torch.arange(t) + 0.5) / t).repeat(2, 1)
        out = stretch(times.double(), start, rate)
        wanted = start.double()[:, None] + ((torch.arange(t) + 0.5) / t).double() / rate[:, None]
        inner = slice(1, -1)  # the first frame of a window starting at 0 clamps to frame 0
        assert torch.allclose(out[:, inner], wanted[:, inner], atol=1e-9)


def test_time_stretch_changes_only_the_current_speakers_rows(fresh):
    model, bank = fresh
    batch = bank.sample(8, torch.Generator().manual_seed(0))
    current = torch.tensor([True, False] * 4)
    batch = replace(batch, current=current)
    loop = GanLoop(model, LoopConfig(iterations=1, batch_size=8), lambda loop: batch)
    out = TimeStretch(probability=1.0, max_rate=1.5, seed=0).transform_batch(loop, batch)
    for row in range(8):
        same = torch.equal(out.audio[row], batch.audio[row])
        assert same == (not current[row])
        assert torch.equal(out.target[row], batch.target[row]) == same
        # labels are the row's own labels, moved in time
        assert set(out.modes[row].tolist()) <= set(batch.modes[row].tolist())
    assert torch.equal(out.speaker, batch.speaker) and torch.equal(out.current, current)
    never = TimeStretch(probability=0.0).transform_batch(loop, batch)
    assert torch.equal(never.audio, batch.audio) and torch.equal(never.target, batch.target)
    cached = replace(batch, audio_features=torch.zeros(8, 8, 64))
    with pytest.raises(ConfigError, match="cached audio-encoder features"):
        TimeStretch().transform_batch(loop, cached)


@pytest.mark.parametrize("bad", [{"probability": 1.5}, {"max_rate": 0.9}, {"seed": -1}])
def test_bad_stretch_settings_are_refused_by_name(bad):
    with pytest.raises(ConfigError, match=next(iter(bad))):
        TimeStretch(**bad)


def test_crop_cuts_every_stream_at_the_data_layers_span(fresh, tiny_corpus):
    """A cut row is what the data layer gives for a window of that length at that start."""
    model, bank = fresh
    exp = tiny_corpus.source.train.subset(minutes=1, seed=0)
    clip = exp.clips[0]  # the bank's window 0 is its first 64 frames
    assert clip.num_frames >= 64
    batch = bank.take(torch.tensor([0, 0, 0]))
    features = torch.arange(3 * 5 * 64, dtype=torch.float32).view(3, 5, 64)
    batch = replace(batch, audio_features=features)
    starts = torch.tensor([0, 7, 16])
    out = crop(batch, starts, 48, 64)
    assert out.frames == 48 and out.audio.shape == (3, 320, batch.audio.shape[2])
    for b, s in enumerate(starts.tolist()):
        assert np.array_equal(out.audio[b].numpy(), audio_span(clip.audio, s, 48))
        assert torch.equal(out.target[b], batch.target[b, s : s + 48])
        assert torch.equal(out.modes[b], batch.modes[b, s : s + 48])
        assert torch.equal(out.audio_features[b], features[b, :, s : s + 48])
    assert torch.equal(out.speaker, batch.speaker) and torch.equal(out.current, batch.current)


def test_random_crop_cuts_a_share_of_the_batches_and_refuses_a_length_it_cannot_cut(fresh):
    model, bank = fresh
    batch = bank.sample(8, torch.Generator().manual_seed(0))
    loop = GanLoop(model, LoopConfig(iterations=1, batch_size=8), lambda loop: batch)
    always = RandomCrop(frames=40, probability=1.0, seed=0)
    outs = [always.transform_batch(loop, batch) for _ in range(4)]
    assert all(o.frames == 40 and o.target.shape[1] == 40 for o in outs)
    assert len({tuple(o.target[:, 0, 0].tolist()) for o in outs}) > 1  # starts are drawn
    never = RandomCrop(probability=0.0).transform_batch(loop, batch)
    assert never is batch
    some = RandomCrop(probability=0.5, seed=0)
    cut = [some.transform_batch(loop, batch).frames == 48 for _ in range(40)]
    assert 5 < sum(cut) < 35
    with pytest.raises(ConfigError, match="64 frames"):
        RandomCrop(frames=64).transform_batch(loop, batch)
    for bad in ({"frames": 4}, {"probability": -0.1}, {"seed": -1}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            RandomCrop(**bad)
    with pytest.raises(ValueError, match="different lengths"):
        merge_batches([outs[0], batch])


@pytest.mark.parametrize("strategy", ["adapter", "cdiffgan", "mergan-ra", "diffgan"])
def test_strategies_learn_on_cropped_batches(tiny_agent, tiny_corpus, strategy):
    """The generator makes the cut length and every strategy's terms take it; cached encoder
    features stay cached (they are cut too)."""
    target = tiny_corpus.targets[0]
    subset = target.train.subset(minutes=1, seed=0)

    class _Lengths(LoopPlugin):
        def __init__(self):
            self.seen: list[tuple[int | None, bool]] = []

        def before_g_step(self, loop):
            self.seen.append((loop.batch.frames, loop.batch.audio_features is not None))

    lengths = _Lengths()
    agent = copy.deepcopy(tiny_agent)
    cut = RandomCrop(frames=40, probability=1.0)
    agent.learn_speaker(target.name, subset, strategy=strategy, seed=0, holdout=0.0,
                        iterations=6, plugins=[cut, lengths])  # fmt: skip
    assert lengths.seen and all(frames == 40 for frames, _ in lengths.seen)
    if strategy == "adapter":
        assert all(cached for _, cached in lengths.seen)
    poses = agent.generate(features=target.test.clips[0].audio, speaker=target.name)
    assert np.isfinite(poses).all()
