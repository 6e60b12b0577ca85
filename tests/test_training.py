"""Tests of the shared GAN loop and of pretraining (SPEC 3, 5, 8)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import personalize.training as training_module
from personalize.batching import (
    Rehearsal,
    SizeWeightedMix,
    SpeakerBalancedMix,
    WindowBank,
    merge_batches,
    new_speaker_rows,
)
from personalize.errors import ConfigError, DataError
from personalize.progress import ProgressBar
from personalize.training import (
    HOOKS,
    Distributed,
    GanLoop,
    LoopConfig,
    LoopPlugin,
    adv_discriminator_loss,
    adv_generator_loss,
    id_loss,
    mix_loss,
    pretrain,
    rec_loss,
    seeded_rng,
    uniform_mix,
)

# -- loss terms on hand-computed cases ------------------------------------------------------


def test_rec_loss_is_mean_l1():
    pred = torch.tensor([[1.0, 2.0], [3.0, -4.0]])
    assert float(rec_loss(pred, torch.zeros(2, 2))) == pytest.approx(2.5)
    assert float(rec_loss(pred, pred)) == 0.0


def test_cauchy_rec_loss_by_hand():
    # residuals 1, 2, 3, -4 at scale 0.5: 0.5 * log(1 + (r / 0.5)^2) = 0.5 * log(1 + 4 r^2)
    pred = torch.tensor([[1.0, 2.0], [3.0, -4.0]], requires_grad=True)
    wanted = 0.5 * (math.log(5) + math.log(17) + math.log(37) + math.log(65)) / 4
    loss = rec_loss(pred, torch.zeros(2, 2), "cauchy", 0.5)
    assert float(loss) == pytest.approx(wanted)
    assert float(rec_loss(pred, pred, "cauchy", 0.5)) == 0.0
    # the gradient 2rc / (c^2 + r^2) / n: at r = c it is the L1's slope (1 / n), far out it falls
    loss.backward()
    slope = [2 * r * 0.5 / (0.25 + r * r) / 4 for r in (1.0, 2.0, 3.0, -4.0)]
    assert torch.allclose(pred.grad.flatten(), torch.tensor(slope))
    at_scale = torch.tensor([0.5], requires_grad=True)
    rec_loss(at_scale, torch.zeros(1), "cauchy", 0.5).backward()
    assert float(at_scale.grad) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="huber"):
        rec_loss(pred, pred, "huber")


def test_adversarial_losses_with_known_scores():
    assert float(adv_generator_loss(torch.tensor([1.0, 0.0, 0.5]))) == pytest.approx(0.5)
    assert float(adv_discriminator_loss(torch.ones(2, 3), torch.zeros(2, 3))) == 0.0
    assert float(adv_discriminator_loss(torch.zeros(4), torch.ones(4))) == pytest.approx(1.0)
    # 0.5 * (|0.5 - 1| + |0.25|)
    real, fake = torch.tensor([0.5]), torch.tensor([0.25])
    assert float(adv_discriminator_loss(real, fake)) == pytest.approx(0.375)


def test_mix_and_id_cross_entropies():
    # Uniform logits over M modes: CE = log M at every frame.
    logits = torch.zeros(2, 8, 5)
    modes = torch.randint(0, 8, (2, 5))
    assert float(mix_loss(logits, modes)) == pytest.approx(math.log(8), rel=1e-6)
    # One frame, two modes, logits (0, ln 3): p(mode 1) = 3/4.
    logits = torch.tensor([[[0.0], [math.log(3.0)]]])
    assert float(mix_loss(logits, torch.tensor([[1]]))) == pytest.approx(-math.log(0.75))
    assert float(mix_loss(logits, torch.tensor([[0]]))) == pytest.approx(-math.log(0.25))
    style = torch.tensor([[0.0, 0.0], [2.0, 0.0]])
    expected = 0.5 * (math.log(2) + math.log(1 + math.exp(-2)))
    assert float(id_loss(style, torch.tensor([1, 0]))) == pytest.approx(expected, rel=1e-6)


# -- fixtures: a tiny experience and an untrained but initialised model ------------------------


@pytest.fixture(scope="module")
def small_source(tiny_corpus):
    """One minute of the tiny corpus's source speaker (14 windows of 64 frames)."""
    return tiny_corpus.source.train.subset(minutes=1, seed=0)


def _state(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _fresh(small_source, seed: int = 0):
    """A model with statistics, audio normalization and mode centers, before any step."""
    result = pretrain(small_source, iterations=0, batch_size=8, seed=seed, device="cpu")
    bank = WindowBank(small_source.windows(), result.stats, 0, result.model.mode_centers.numpy())
    return result.model, bank


def test_the_loop_uses_the_chosen_rec_loss(small_source):
    model, bank = _fresh(small_source)
    batch = bank.sample(4, torch.Generator().manual_seed(0))
    for kind in ("l1", "cauchy"):
        loop = GanLoop(model, LoopConfig(iterations=1, batch_size=4, rec_loss=kind, rec_scale=0.3),
                       lambda loop: batch)  # fmt: skip
        with torch.no_grad():
            out = loop.generate(batch, None)
            terms = loop.generator_terms(batch, out)
        assert float(terms["rec"]) == pytest.approx(
            float(rec_loss(out.poses, batch.target, kind, 0.3))
        )
    assert LoopConfig().rec_loss == "l1"
    for bad in ({"rec_loss": "l2"}, {"rec_scale": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LoopConfig(**bad)


# -- determinism ------------------------------------------------------------------------


def test_pretraining_is_deterministic_per_seed(small_source):
    kwargs = dict(iterations=4, batch_size=8, device="cpu")
    a = pretrain(small_source, seed=0, **kwargs)
    b = pretrain(small_source, seed=0, **kwargs)
    c = pretrain(small_source, seed=1, **kwargs)
    sa, sb, sc = _state(a.model), _state(b.model), _state(c.model)
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    assert [h["d_step"] for h in a.history] == [h["d_step"] for h in b.history]
    assert a.history == b.history
    differs = [k for k in sa if not torch.equal(sa[k], sc[k])]
    assert "generator.output.weight" in differs and "discriminator.score.weight" in differs
    assert a.iterations == 4 and a.speakers == [small_source.speaker] and a.seconds > 0
    assert not a.model.training


PINNED_PRETRAIN = dict(
    d_steps=[False, False, True, False],
    losses=[0.8780348897, 0.783262074, 0.5222173929, 0.8020356297],
    abs_sum=20807.688286786866,
    output_sum=1.462125972378999,
    score_sum=0.32796449316083454,
)
"""``pretrain(small_source, iterations=4, batch_size=8, seed=0)`` as recorded on the code before
issue 14 (which replaced its global ``torch.manual_seed`` by :func:`seeded_rng`): the loss of
each step (L_rec of G steps, D's loss of D steps), the sum of |w| over every float tensor of the
state dict, and the sums of the output layer's and D's score weights. Exact on the recording
machine; the tolerances only absorb other CPUs' float rounding."""


PINNED_SCRIPT = """
import json, sys
import torch
sys.path.insert(0, "tests")
from conftest import TINY_CORPUS
from personalize import synthetic
from personalize.training import pretrain

source = synthetic.make_corpus(**TINY_CORPUS).source.train.subset(minutes=1, seed=0)
torch.manual_seed(1234)
before = torch.random.get_rng_state()
result = pretrain(source, iterations=4, batch_size=8, seed=0, device="cpu")
state = result.model.state_dict()
print(json.dumps({
    "rng_untouched": bool(torch.equal(torch.random.get_rng_state(), before)),
    "d_steps": [h["d_step"] for h in result.history],
    "losses": [h["rec"] if "rec" in h else h["d"] for h in result.history],
    "abs_sum": sum(float(v.double().abs().sum()) for v in state.values() if v.is_floating_point()),
    "output_sum": float(result.model.generator.output.weight.detach().double().sum()),
    "score_sum": float(result.model.discriminator.score.weight.detach().double().sum()),
}))
"""


def test_pretraining_gives_the_pinned_model_and_leaves_the_global_rng_alone():
    """In a fresh interpreter, as recorded. Inside a long test process the same call drifts by
    float rounding that depends on what ran before (full-suite runs gave D's loss 1.03e-5 and
    the output layer's sum 1.8e-4 away, relative; Adam turns rounding in near-zero gradients
    into whole steps), so the check runs where nothing ran before it."""
    import json
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", PINNED_SCRIPT], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1], timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.strip().splitlines()[-1])
    pinned = PINNED_PRETRAIN
    assert got["rng_untouched"], "pretrain moved the global RNG"
    assert got["d_steps"] == pinned["d_steps"]
    # The tolerances absorb another CPU's rounding. An AVX-512 CPU (AMD EPYC, nineteenth
    # session) gave losses up to 9.7e-6 away (relative), |w| 4.0e-7, and the signed sums, which
    # cancel, 2.7e-4 (output layer) and 9.6e-4 (D's score) away in absolute terms. Seed 1
    # moves every loss by 13 % or more; iterations=5 (another lr schedule) moves the signed
    # sums by 0.02 and 0.07.
    assert got["losses"] == pytest.approx(pinned["losses"], rel=1e-4)
    assert got["abs_sum"] == pytest.approx(pinned["abs_sum"], rel=1e-5)
    assert got["output_sum"] == pytest.approx(pinned["output_sum"], abs=5e-3)
    assert got["score_sum"] == pytest.approx(pinned["score_sum"], abs=5e-3)


def test_seeded_rng_draws_as_manual_seed_and_restores_the_caller_state():
    torch.manual_seed(7)
    before = torch.random.get_rng_state()
    with seeded_rng(3):
        inside = torch.randn(5)
    assert torch.equal(torch.random.get_rng_state(), before)
    torch.manual_seed(3)
    assert torch.equal(inside, torch.randn(5))


def test_pretraining_rejects_duplicate_speakers(small_source):
    with pytest.raises(DataError, match="distinct speakers"):
        pretrain([small_source, small_source], iterations=0)
    with pytest.raises(DataError, match="at least one"):
        pretrain([], iterations=0)


# -- what a step may change -----------------------------------------------------------------


def test_trainable_subset_leaves_other_parameters_bit_identical(small_source):
    model, bank = _fresh(small_source)
    gen = model.generator
    block = list(gen.block("decoder.3").parameters())
    before = _state(model)
    loop = GanLoop(
        model, LoopConfig(iterations=3, batch_size=8, d_prob=0.0),
        lambda loop: bank.sample(8, loop.sampler), trainable=block,
    )  # fmt: skip
    loop.train()
    after = _state(model)
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed == {
        "generator.decoder.3.conv.weight",
        "generator.decoder.3.conv.bias",
        "generator.decoder.3.norm.weight",
        "generator.decoder.3.norm.bias",
    }
    assert all(not h["d_step"] for h in loop.history) and len(loop.history) == 3


def test_d_steps_change_only_the_critics_and_can_be_frozen(small_source):
    model, bank = _fresh(small_source)
    before = _state(model)
    GanLoop(model, LoopConfig(iterations=2, batch_size=8, d_prob=1.0),
            lambda loop: bank.sample(8, loop.sampler)).train()  # fmt: skip
    after = _state(model)
    changed = {k.split(".")[0] for k in before if not torch.equal(before[k], after[k])}
    # One speaker: P's cross-entropy is 0, so only D moves; the generator never does.
    assert changed == {"discriminator"}
    frozen = GanLoop(model, LoopConfig(iterations=2, batch_size=8, d_prob=1.0),
                     lambda loop: bank.sample(8, loop.sampler), train_critics=False)  # fmt: skip
    frozen.train()
    again = _state(model)
    assert all(torch.equal(after[k], again[k]) for k in after)
    assert frozen.history == []


class _Iterates(LoopPlugin):
    """Records the trained weights after every G step (before any plugin after it runs)."""

    def __init__(self):
        self.steps: list[list[torch.Tensor]] = []

    def before_training(self, loop):
        self.start = [p.detach().clone() for p in loop.g_params]

    def after_g_step(self, loop):
        self.steps.append([p.detach().clone() for p in loop.g_params])


def test_weight_average_ends_at_the_moving_average_of_the_iterates(small_source):
    model, bank = _fresh(small_source)
    block = list(model.generator.block("output").parameters())
    probe, decay = _Iterates(), 0.5
    loop = GanLoop(
        model, LoopConfig(iterations=6, batch_size=8, d_prob=0.5, seed=3),
        lambda loop: bank.sample(8, loop.sampler), trainable=block,
        plugins=[probe, training_module.WeightAverage(decay)],
    )  # fmt: skip
    loop.train()
    g_steps = sum(not h["d_step"] for h in loop.history)
    assert len(probe.steps) == g_steps >= 2
    expected = probe.start
    for step in probe.steps:  # avg <- decay * avg + (1 - decay) * w, once per G step
        expected = [decay * a + (1 - decay) * w for a, w in zip(expected, step, strict=True)]
    for p, e, last in zip(block, expected, probe.steps[-1], strict=True):
        torch.testing.assert_close(p.detach(), e)
        assert not torch.equal(p.detach(), last)  # not the last iterate
    with pytest.raises(ConfigError, match=r"\[0, 1\)"):
        training_module.WeightAverage(1.0)


class _StepProbe(LoopPlugin):
    """Records the trained weights before and after every G step's other plugins."""

    def __init__(self):
        self.before: list[list[torch.Tensor]] = []

    def before_training(self, loop):
        self.start = [p.detach().clone() for p in loop.g_params]

    def after_g_step(self, loop):
        self.before.append([p.detach().clone() for p in loop.g_params])


def test_decay_to_start_pulls_each_g_step_back_towards_the_starting_weights(small_source):
    model, bank = _fresh(small_source)
    block = list(model.generator.block("output").parameters())
    probe, rate, lr = _StepProbe(), 20.0, 1e-2
    after = _Iterates()
    loop = GanLoop(
        model, LoopConfig(iterations=6, batch_size=8, d_prob=0.5, seed=3, lr=lr),
        lambda loop: bank.sample(8, loop.sampler), trainable=block,
        plugins=[probe, training_module.DecayToStart(rate), after],
    )  # fmt: skip
    loop.train()
    assert len(probe.before) == len(after.steps) >= 2
    for stepped, decayed in zip(probe.before, after.steps, strict=True):
        for w, d, w0 in zip(stepped, decayed, probe.start, strict=True):
            # w <- w - lr * rate * (w - w0): a fraction 0.2 of the way back to the start
            torch.testing.assert_close(d, w - lr * rate * (w - w0))
    moved = sum(
        float((d - w).abs().sum()) for d, w in zip(after.steps[-1], probe.start, strict=True)
    )
    assert moved > 0  # the Adam steps still move the weights


def test_decay_to_start_refuses_a_negative_rate():
    with pytest.raises(ConfigError, match="decay rate"):
        training_module.DecayToStart(-1.0)
    with pytest.raises(ConfigError, match="decay rate"):
        training_module.DecayToStart(float("nan"))


class _NormProbe(LoopPlugin):
    """Records the gradient norm left after each step's clipping."""

    def __init__(self):
        self.g, self.d = [], []

    @staticmethod
    def _norm(params) -> float:
        return float(torch.linalg.vector_norm(torch.stack(
            [p.grad.norm() for p in params if p.grad is not None])))  # fmt: skip

    def after_g_step(self, loop):
        self.g.append(self._norm(loop.g_params))

    def after_d_step(self, loop):
        self.d.append(self._norm(loop.critics.parameters()))


def test_gradient_clipping_bounds_the_norm(small_source, monkeypatch):
    model, bank = _fresh(small_source)
    raw = []
    clip = torch.nn.utils.clip_grad_norm_

    def spy(params, max_norm, *args, **kwargs):
        norm = clip(params, max_norm, *args, **kwargs)
        raw.append(float(norm))
        return norm

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", spy)
    probe = _NormProbe()
    loop = GanLoop(model, LoopConfig(iterations=6, batch_size=8, grad_clip=0.01),
                   lambda loop: bank.sample(8, loop.sampler), plugins=[probe])  # fmt: skip
    loop.train()
    assert probe.g and probe.d
    assert min(raw) > 0.01  # the raw norms were larger, so clipping was active ...
    for norm in probe.g + probe.d:  # ... and left exactly the bound
        assert norm == pytest.approx(0.01, rel=1e-3)


# -- hooks, plugins and configuration ----------------------------------------------------


class _Recorder(LoopPlugin):
    def __init__(self):
        self.calls: list[str] = []

    def g_losses(self, loop, batch, output):
        assert output.poses.shape == (len(batch), 64, 96)
        return {"extra": 0.0 * output.poses.mean()}


for _hook in HOOKS:
    setattr(_Recorder, _hook, lambda self, loop, _h=_hook: self.calls.append(_h))


def test_every_hook_fires_in_order(small_source):
    model, bank = _fresh(small_source)
    rec = _Recorder()
    loop = GanLoop(model, LoopConfig(iterations=8, batch_size=8),
                   lambda loop: bank.sample(8, loop.sampler), plugins=[rec])  # fmt: skip
    loop.train()
    assert set(rec.calls) == set(HOOKS)
    assert rec.calls[0] == "before_training" and rec.calls[-1] == "after_training"
    assert rec.calls.count("before_iteration") == rec.calls.count("after_iteration") == 8
    kinds = [h["d_step"] for h in loop.history]
    assert rec.calls.count("before_d_step") == sum(kinds)
    assert rec.calls.count("after_g_step") == len(kinds) - sum(kinds)
    assert all("extra" in h for h in loop.history if not h["d_step"])
    assert all({"rec", "adv", "mix"} <= h.keys() for h in loop.history if not h["d_step"])
    # one speaker's windows: P never learns a speaker, so L_id stays off (GanLoop.id_rows)
    assert not any("id" in h for h in loop.history) and not loop.style_known
    assert all({"d", "style_encoder"} <= h.keys() for h in loop.history if h["d_step"])
    assert loop.iteration == 8 and not model.training


def test_adversarial_weight_ramps_up(small_source):
    model, bank = _fresh(small_source)
    loop = GanLoop(model, LoopConfig(iterations=10, adv_ramp=0.5, adv_weight=2.0),
                   lambda loop: bank.sample(8, loop.sampler))  # fmt: skip
    weights = []
    for i in range(10):
        loop.iteration = i
        weights.append(loop.adv_weight)
    np.testing.assert_allclose(weights[:5], [0.4, 0.8, 1.2, 1.6, 2.0])
    assert weights[5:] == [2.0] * 5


def test_configuration_errors(small_source):
    model, bank = _fresh(small_source)
    with pytest.raises(ConfigError, match="empty"):
        GanLoop(model, LoopConfig(), lambda loop: bank.all(), trainable=[])
    with pytest.raises(ValueError, match="extra"):
        LoopConfig(iteratons=3)
    with pytest.raises(DataError, match="no training windows"):
        uniform_mix([], 8)
    with pytest.raises(DataError, match="no training windows"):
        SpeakerBalancedMix([])


def test_uniform_mix_draws_from_every_bank(small_source):
    model, bank = _fresh(small_source)
    other = WindowBank(small_source.windows(), _fresh_stats(small_source), 1,
                       model.mode_centers.numpy())  # fmt: skip
    loop = GanLoop(model, LoopConfig(), lambda loop: bank.all())
    batch = uniform_mix([bank, other], 64)(loop)
    assert len(batch) == 64 and set(batch.speaker.tolist()) == {0, 1}
    # uniform_mix is SizeWeightedMix with the loop's sampler: the same draws.
    loop.sampler.manual_seed(5)
    a = uniform_mix([bank, other], 16)(loop)
    b = SizeWeightedMix([bank, other]).sample(16, torch.Generator().manual_seed(5))
    assert torch.equal(a.speaker, b.speaker) and torch.equal(a.audio, b.audio)


def test_new_speaker_rows_keeps_each_strategy_rule():
    # One speaker in play: the whole batch, whatever the share.
    assert new_speaker_rows(32, 1) == new_speaker_rows(32, 1, 0.5) == 32
    assert new_speaker_rows(32, 1, rule="floor") == 32
    # The defaults agree: 1/j of 32 for j = 2..32 under both rules.
    for j in range(2, 33):
        assert new_speaker_rows(32, j) == new_speaker_rows(32, j, rule="floor") == 32 // j
    # They differ with more speakers than rows (share keeps one row, floor none) ...
    assert new_speaker_rows(4, 5) == 1 and new_speaker_rows(4, 5, rule="floor") == 0
    # ... and where the float 1/j rounds down (98 * (1/49) = 1.999...).
    assert new_speaker_rows(98, 49) == 1 and new_speaker_rows(98, 49, rule="floor") == 2
    assert new_speaker_rows(32, 3, 0.5) == 16 and new_speaker_rows(8, 2, 1.0) == 8
    with pytest.raises(ConfigError, match="floor"):
        new_speaker_rows(32, 3, 0.5, rule="floor")


def test_rehearsal_puts_the_new_speaker_first(small_source):
    model, bank = _fresh(small_source)
    old = WindowBank(small_source.windows(), _fresh_stats(small_source), 1,
                     model.mode_centers.numpy(), current=False)  # fmt: skip
    batch = Rehearsal(bank, SizeWeightedMix([old]), 8, 3).sample(torch.Generator().manual_seed(0))
    assert batch.speaker.tolist() == [0] * 3 + [1] * 5
    assert batch.current.tolist() == [True] * 3 + [False] * 5
    assert bool(batch.adversarial.all())  # old real windows are shown to D as real
    alone = Rehearsal(bank, None, 8, 8).sample(torch.Generator().manual_seed(0))
    assert alone.speaker.tolist() == [0] * 8


def test_batch_masks_and_the_deprecated_real(small_source):
    model, bank = _fresh(small_source)
    with pytest.warns(DeprecationWarning, match="adversarial"):
        inputs = WindowBank(small_source.windows(), _fresh_stats(small_source), 1,
                            model.mode_centers.numpy(), real=False)  # fmt: skip
    assert (inputs.adversarial, inputs.current) == (False, False)
    batch = merge_batches([bank.take(torch.arange(2)), inputs.take(torch.arange(3))])
    assert batch.current.tolist() == batch.adversarial.tolist() == [True] * 2 + [False] * 3
    with pytest.warns(DeprecationWarning, match="Batch.real"):
        assert torch.equal(batch.real, batch.adversarial)
    sub = batch.select(slice(1, 3))
    assert sub.current.tolist() == [True, False]


@pytest.mark.parametrize("mixture", ["labels", "predicted"])
def test_mixture_labels_reach_the_generator_for_real_rows_only(small_source, mixture):
    model, bank = _fresh(small_source)
    seen = {}

    def spy(*args, **kwargs):
        seen["modes"] = kwargs.get("modes")
        return forward(*args, **kwargs)

    forward = model.generator.forward
    loop = GanLoop(model, LoopConfig(mixture=mixture), lambda loop: bank.all())
    batch = bank.take(torch.arange(4))
    batch.adversarial[2:] = False  # e.g. remembered inputs with pseudo targets
    model.generator.forward = spy
    try:
        loop.generate(batch, None)
    finally:
        del model.generator.forward
    if mixture == "predicted":
        assert seen["modes"] is None
    else:
        assert torch.equal(seen["modes"][:2], batch.modes[:2])
        assert bool((seen["modes"][2:] == -1).all())


def _fresh_stats(exp):
    from personalize.data.poses import PoseStats

    return PoseStats.fit(exp.windows().poses)


def test_batch_shard_takes_every_world_th_row(small_source):
    model, bank = _fresh(small_source)
    batch = bank.take(torch.arange(8))
    shard = batch.shard(1, 2)
    assert len(shard) == 4
    assert torch.equal(shard.audio, batch.audio[1::2])
    assert torch.equal(shard.target, batch.target[1::2])
    assert torch.equal(shard.modes, batch.modes[1::2])


def test_distributed_from_env_without_torchrun(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    dist = Distributed.from_env()
    assert (dist.rank, dist.world_size, dist.enabled) == (0, 1, False)
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert not Distributed.from_env().enabled


# -- progress -----------------------------------------------------------------------------


class _FakeProgress:
    instances: list[_FakeProgress] = []

    def __init__(self, *columns, **kwargs):
        self.kwargs, self.updates, self.closed = kwargs, [], False
        _FakeProgress.instances.append(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.closed = True

    def add_task(self, description, total, **fields):
        self.description, self.total = description, total
        return 0

    def update(self, task, advance=0, **fields):
        self.updates.append((advance, fields))


def test_progress_bar_plugin(small_source, monkeypatch):
    import personalize.progress

    monkeypatch.setattr(personalize.progress, "Progress", _FakeProgress)
    monkeypatch.setattr(personalize.progress, "_stderr_is_terminal", lambda: True)  # the bar
    _FakeProgress.instances.clear()
    model, bank = _fresh(small_source)
    loop = GanLoop(model, LoopConfig(iterations=5, batch_size=8),
                   lambda loop: bank.sample(8, loop.sampler),
                   plugins=[ProgressBar("pretraining source")])  # fmt: skip
    loop.train()
    (bar,) = _FakeProgress.instances
    assert bar.description == "pretraining source" and bar.total == 5 and bar.closed
    assert sum(a for a, _ in bar.updates) == 5
    infos = [f["info"] for _, f in bar.updates if "info" in f]
    assert infos and all(i.startswith("L_rec ") for i in infos)
    assert bar.kwargs.get("transient") is True
    loop.train(2)  # a second run gets a fresh bar over its own iterations
    assert _FakeProgress.instances[-1].total == 2 and _FakeProgress.instances[-1].closed
    count = len(_FakeProgress.instances)
    GanLoop(model, LoopConfig(iterations=2, batch_size=8),
            lambda loop: bank.sample(8, loop.sampler)).train()  # fmt: skip
    assert len(_FakeProgress.instances) == count  # no plugin: no bar at all
    # progress= on pretrain is a convenience that adds the plugin (True: label "training").
    pretrain(small_source, iterations=2, batch_size=8, device="cpu", progress=True)
    assert len(_FakeProgress.instances) == count + 1
    assert _FakeProgress.instances[-1].description == "training"
    pretrain(small_source, iterations=2, batch_size=8, device="cpu", progress=False)
    assert len(_FakeProgress.instances) == count + 1


def test_progress_bar_closes_when_training_raises(small_source, monkeypatch):
    import personalize.progress

    monkeypatch.setattr(personalize.progress, "Progress", _FakeProgress)
    monkeypatch.setattr(personalize.progress, "_stderr_is_terminal", lambda: True)  # the bar
    _FakeProgress.instances.clear()
    model, bank = _fresh(small_source)

    def failing(loop):
        if loop.iteration == 2:
            raise RuntimeError("boom")
        return bank.sample(8, loop.sampler)

    loop = GanLoop(model, LoopConfig(iterations=5, batch_size=8), failing,
                   plugins=[ProgressBar()])  # fmt: skip
    with pytest.raises(RuntimeError, match="boom"):
        loop.train()
    (bar,) = _FakeProgress.instances
    assert bar.closed and sum(a for a, _ in bar.updates) == 2


def test_training_module_does_not_import_rich():
    """rich belongs to the progress plugin: the loop takes plugins, not a progress flag."""
    tree = ast.parse(Path(training_module.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert "rich" not in imported


# -- hook names are checked -------------------------------------------------------------


@pytest.mark.parametrize("name", ["after_iteraton", "before_step", "after_everything", "g_loss",
                                  "transform_nosie"])  # fmt: skip
def test_misnamed_hook_is_refused_at_class_definition(name):
    with pytest.raises(ConfigError, match=repr(name)) as err:
        type("Misnamed", (LoopPlugin,), {name: lambda self, loop: None})
    if name == "after_iteraton":
        assert "did you mean 'after_iteration'" in str(err.value)


def test_hook_names_are_checked_when_the_loop_is_built(small_source):
    model, bank = _fresh(small_source)

    class Fine(LoopPlugin):
        def after_iteration(self, loop): ...

        def draw(self, loop): ...  # a public helper that looks like no hook

        def _after_helper(self): ...  # private names are free

    GanLoop(model, LoopConfig(), lambda loop: bank.all(), plugins=[Fine()])
    sneaky = Fine()
    sneaky.after_iteratoin = lambda loop: None  # set on the instance, after the class check
    with pytest.raises(ConfigError, match="after_iteratoin"):
        GanLoop(model, LoopConfig(), lambda loop: bank.all(), plugins=[sneaky])

    class Duck:
        def after_iteration(self, loop): ...

    with pytest.raises(ConfigError, match="subclass personalize.training.LoopPlugin"):
        GanLoop(model, LoopConfig(), lambda loop: bank.all(), plugins=[Duck()])


# -- pretraining learns ---------------------------------------------------------------------


def test_pretrain_scores_validation_next_to_the_mean_pose(small_source, tiny_corpus):
    from personalize.evaluation import evaluate_model, mean_pose_scores

    test = tiny_corpus.source.test
    result = pretrain(small_source, iterations=2, batch_size=8, device="cpu", validation=test)
    assert set(result.validation) == set(result.baseline) == {
        "pck", "l1", "fid", "w1_speed", "w1_accel",
        "bc", "diversity", "grounding_pck", "grounding_bc",
    }  # fmt: skip
    assert result.baseline == mean_pose_scores(result.stats, test)
    assert result.validation == evaluate_model(result.model, result.stats, test, 0)


def test_pretraining_learns_the_motion_of_the_source(tiny_agent_session, tiny_corpus):
    """The session's tiny agent (400 iterations on 4 minutes) against the mean pose.

    Held-out FID and the W1 distances of joint speed and acceleration fall far below those of
    the constant mean pose. PCK does not reliably beat the mean pose at this budget: measured
    over seeds it stays within a few points of it (below while the adversarial weight ramps
    up), so the test only requires that it does not collapse (see docs/performance.md).
    """
    from personalize.evaluation import evaluate_model, mean_pose_scores

    agent, test = tiny_agent_session, tiny_corpus.source.test
    scores = evaluate_model(agent.model, agent.stats, test, 0)
    base = mean_pose_scores(agent.stats, test)
    assert scores["fid"] < 0.6 * base["fid"]
    assert scores["w1_speed"] < 0.6 * base["w1_speed"]
    assert scores["w1_accel"] < base["w1_accel"]
    assert scores["pck"] > base["pck"] - 0.1
    rec = [h["rec"] for h in agent.pretrain_result.history if "rec" in h]
    assert np.mean(rec[-20:]) < np.mean(rec[:20])
