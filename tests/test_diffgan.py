"""Defining properties of ``diffgan`` and ``cdiffgan`` (SPEC 5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from personalize.strategies.cdiffgan import ccf_loss
from personalize.strategies.diffgan import (
    diff_loss,
    optimize_shift,
    shift_mask,
    trainable_parameters,
)

from personalize.errors import ConfigError

FAST = dict(iterations=16, shift_steps=5)


def _exp(corpus, i):
    target = corpus.targets[i]
    return target.name, target.train.subset(minutes=1, seed=0)


def test_shift_mask_keeps_exactly_k_time_steps():
    torch.manual_seed(0)
    z = torch.randn(3, 16, 64)
    z_star = z + torch.randn(3, 16, 64)
    mask = shift_mask(z, z_star, k=10)
    assert mask.shape == (3, 1, 64)
    assert torch.all(mask.sum(dim=-1) == 10)
    assert set(mask.unique().tolist()) <= {0.0, 1.0}
    # The kept steps are the ones with the largest channel-mean shift.
    score = (z - z_star).abs().mean(1)
    kept = score[mask[:, 0].bool()].view(3, 10)
    dropped = score[~mask[:, 0].bool()].view(3, 54)
    assert torch.all(kept.min(dim=1).values >= dropped.max(dim=1).values)


def test_diff_loss_is_zero_when_z_star_equals_the_activation(tiny_agent):
    gen = tiny_agent.model.generator
    audio = torch.randn(2, 427, 64)
    _, logits, acts = gen(audio, torch.zeros(2, dtype=torch.long), with_activations=True)
    z_l = acts[4]
    z_hat = gen.decoder[3](acts[3].detach())  # recomputed from the detached input
    mask = shift_mask(z_l, z_l + 1.0, k=10)
    assert float(diff_loss(z_l.detach(), z_hat, mask)) == 0.0
    assert float(diff_loss(z_l.detach() + 1.0, z_hat, mask)) == pytest.approx(10 / 64)


def test_shift_optimization_moves_towards_the_target(tiny_agent):
    gen = tiny_agent.model.generator
    torch.manual_seed(0)
    audio = torch.randn(2, 427, 64)
    target = torch.randn(2, 64, 96)
    _, logits, acts = gen(audio, torch.zeros(2, dtype=torch.long), with_activations=True)
    z_l = acts[4].detach()
    before = (gen.head(z_l, logits) - target).abs().mean()
    z_star = optimize_shift(tiny_agent.model, z_l, logits, target, 3, steps=30, lr=1.0)
    after = (gen.head(z_star, logits) - target).abs().mean()
    assert float(after) < float(before)
    assert all(p.grad is None for p in gen.parameters())  # weights stay frozen


def test_diffgan_leaves_parameters_outside_the_trainable_set_bit_identical(tiny_agent, tiny_corpus):
    before = {k: v.clone() for k, v in tiny_agent.model.generator.state_dict().items()}
    name, exp = _exp(tiny_corpus, 0)
    tiny_agent.learn_speaker(name, exp, strategy="diffgan", **FAST)
    gen = tiny_agent.model.generator
    blocks = ["decoder", "output", "cluster", "style"]
    trained = {id(p) for p in trainable_parameters(tiny_agent.model, blocks)}
    changed = []
    for key, param in gen.named_parameters():
        if key.startswith("style.") or key.startswith("latent."):
            continue  # the tables grew by one row; compared row-wise below
        same = torch.equal(param, before[key])
        if id(param) not in trained:
            assert same, f"{key} is outside the trainable set but changed"
        elif not same:
            changed.append(key)
    assert changed, "no trainable parameter changed"
    # diffgan trains only on the new speaker, so the old rows of both tables are untouched.
    for table in ("style.weight", "latent.weight"):
        old = before[table]
        assert torch.equal(gen.state_dict()[table][: len(old)], old)
    assert torch.equal(gen.state_dict()["encoder.project.weight"], before["encoder.project.weight"])


def test_cdiffgan_keeps_inputs_only_and_balances_batches(tiny_agent, tiny_corpus, monkeypatch):
    import personalize.strategies.cdiffgan as cd

    for i in range(2):
        name, exp = _exp(tiny_corpus, i)
        tiny_agent.learn_speaker(name, exp, strategy="cdiffgan", **FAST)
    for name in (tiny_corpus.targets[0].name, tiny_corpus.targets[1].name):
        memory = tiny_agent.memory[name]
        assert memory.kind == "inputs"
        assert "audio" in memory.tensors and "poses" not in memory.tensors
        assert tiny_agent.registry.get(name).memory_bytes == memory.nbytes > 0

    # Third speaker: j = 3, so each batch holds 32 // 3 = 10 new-speaker windows, and the
    # discriminator only ever sees those (real + generated in D steps, generated in G steps):
    # they are the only rows that are adversarial, and the only current ones.
    seen_batches, d_inputs = [], []
    original = cd.CDiffGAN.run_loop

    def spy_run_loop(self, ctx, batch_fn, **kw):
        def spying(loop):
            batch = batch_fn(loop)
            seen_batches.append(batch)
            return batch

        handle = ctx.model.discriminator.register_forward_hook(
            lambda mod, args, out: d_inputs.append(args[0].shape[0])
        )
        try:
            return original(self, ctx, spying, **kw)
        finally:
            handle.remove()

    # monkeypatch deletes the class attribute afterwards: assigning ``original`` back would
    # leave CDiffGAN with its own run_loop, hiding later patches of Strategy.run_loop.
    monkeypatch.setattr(cd.CDiffGAN, "run_loop", spy_run_loop)
    name, exp = _exp(tiny_corpus, 2)
    tiny_agent.learn_speaker(name, exp, strategy="cdiffgan", **FAST)
    monkeypatch.undo()
    new_row = tiny_agent.registry.get(name).row
    assert seen_batches
    for batch in seen_batches:
        assert len(batch) == 32
        assert int(batch.current.sum()) == 32 // 3
        assert torch.equal(batch.adversarial, batch.current)
        assert torch.all(batch.speaker[batch.current] == new_row)
        assert not torch.any(batch.speaker[~batch.current] == new_row)
    assert d_inputs and set(d_inputs) <= {32 // 3, 2 * (32 // 3)}


def test_ccf_loss_is_an_l1():
    a = torch.zeros(2, 64, 96)
    assert float(ccf_loss(a, a)) == 0.0
    assert float(ccf_loss(a + 0.5, a)) == pytest.approx(0.5)


def test_remembered_pseudo_targets_come_from_the_previous_generator(tiny_agent, tiny_corpus):
    from personalize.strategies.cdiffgan import Reminiscences

    name, exp = _exp(tiny_corpus, 0)
    tiny_agent.learn_speaker(name, exp, strategy="cdiffgan", **FAST)
    from personalize.strategies.base import LearningContext

    model = tiny_agent.model
    ctx = LearningContext(
        model=model.clone(), previous=model, stats=tiny_agent.stats, experience=exp,
        speaker="next", row=model.num_speakers, old_rows=[0, 1], memory=tiny_agent.memory,
        device=model.device,
    )  # fmt: skip
    rem = Reminiscences(ctx)
    batch = rem.sample(4, torch.Generator().manual_seed(0))
    expected, _ = model.generator(batch.audio, batch.speaker, batch.text)
    assert torch.allclose(batch.target, expected)
    assert not bool(batch.adversarial.any()) and not bool(batch.current.any())
    assert np.all(batch.speaker.numpy() == 1)


def test_cross_reminiscences_pair_old_speakers_with_other_inputs(tiny_agent, tiny_corpus):
    from personalize.strategies.base import LearningContext
    from personalize.strategies.cdiffgan import Reminiscences

    for i in (0, 1):
        name, exp = _exp(tiny_corpus, i)
        tiny_agent.learn_speaker(name, exp, strategy="cdiffgan", **FAST)
    model, (_, new) = tiny_agent.model, _exp(tiny_corpus, 2)
    ctx = LearningContext(
        model=model.clone(), previous=model, stats=tiny_agent.stats, experience=new,
        speaker="next", row=model.num_speakers, old_rows=[0, 1, 2], memory=tiny_agent.memory,
        device=model.device,
    )  # fmt: skip
    own = {int(m.row): m.windows().audio for m in ctx.kept("audio")}
    assert sorted(own) == [1, 2]
    plain = Reminiscences(ctx)
    assert plain.cross_banks == [] and len(plain.sample(8, torch.Generator()).audio) == 8
    rem = Reminiscences(ctx, cross=0.25)
    # each old speaker with the other old speaker's inputs and with the new speaker's
    assert sorted(b.speaker_row for b in rem.cross_banks) == [1, 1, 2, 2]
    batch = rem.sample(8, torch.Generator().manual_seed(0))
    expected, _ = model.generator(batch.audio, batch.speaker, batch.text)
    torch.testing.assert_close(batch.target, expected)
    assert not bool(batch.adversarial.any()) and not bool(batch.current.any())

    def owner(audio: torch.Tensor, row: int) -> bool:
        return any(bool((torch.from_numpy(w) == audio).all()) for w in own[row])

    crossed = [not owner(a, int(r)) for a, r in zip(batch.audio, batch.speaker, strict=True)]
    assert crossed == [False] * 6 + [True] * 2  # round(8 · 0.25) crossed rows, drawn last
    with pytest.raises(ConfigError, match="cross_reminiscences"):
        tiny_agent.learn_speaker("next", new, strategy="cdiffgan", cross_reminiscences=1.5)


@pytest.mark.parametrize("mixture", ["soft", "hard"])
def test_closed_form_shift_matches_autograd_through_the_head(mixture):
    from personalize.strategies.diffgan import optimize_shift

    from personalize.model import GestureModel, preset_config

    torch.manual_seed(0)
    model = GestureModel(preset_config("cpu", mixture=mixture))
    gen, last = model.generator, len(model.generator.decoder) - 1
    z = torch.randn(6, gen.config.decoder_channels * gen.config.num_modes, 64)
    logits, target = torch.randn(6, gen.config.num_modes, 64), torch.randn(6, 64, 96)
    z_star = z.clone().requires_grad_(True)
    for _ in range(100):  # the definition: SGD on ‖head(z*) − Y‖₁ by autograd
        loss = (gen.head(z_star, logits) - target).abs().sum() / (6 * 64)
        (grad,) = torch.autograd.grad(loss, z_star)
        with torch.no_grad():
            z_star -= 1.0 * grad
    fast = optimize_shift(model, z, logits, target, last, 100, 1.0)
    # Float rounding can flip sign(out − Y) where out ≈ Y: a few elements drift (by ~1e-4 with
    # the soft mixture; a hard one puts each frame's full step on one mode, so up to ~1e-2).
    diff = (fast - z_star.detach()).abs()
    assert float((diff > 1e-3).float().mean()) < 1e-3
    assert float(diff.max()) < 2e-2
    assert not torch.equal(fast, z)  # it moved


def test_l_diff_uses_the_current_speakers_rows_not_every_row_shown_to_d(tiny_agent, tiny_corpus):
    """On a replay-style batch (old speakers' real rows are adversarial too) L_diff and its mask
    cover only the rows of the speaker being learned."""
    from personalize.strategies.diffgan import DiffGANConfig, GroundingShift

    from personalize.batching import WindowBank, merge_batches
    from personalize.training import GanLoop, LoopConfig

    model, stats = tiny_agent.model, tiny_agent.stats
    centers = model.mode_centers.cpu().numpy()
    new = WindowBank(tiny_corpus.targets[0].train.windows(), stats, 0, centers)
    old = WindowBank(tiny_corpus.targets[1].train.windows(), stats, 0, centers, current=False)
    batch = merge_batches([new.take(torch.arange(3)), old.take(torch.arange(5))])
    assert bool(batch.adversarial.all()) and int(batch.current.sum()) == 3
    plugin = GroundingShift(DiffGANConfig(shift_steps=2), 3)
    loop = GanLoop(model, LoopConfig(), lambda loop: batch)
    terms = plugin.g_losses(loop, batch, loop.generate(batch, None))
    assert set(terms) == {"diff"} and plugin.last_mask.shape[0] == 3
