"""Defining properties of the baselines: minegan, replay, mergan-jtr, mergan-ra, joint (SPEC 5)."""

from __future__ import annotations

import numpy as np
import personalize.strategies.joint as joint_module
import personalize.strategies.mergan_jtr as jtr_module
import pytest
import torch
from personalize.strategies.mergan_ra import MerganRA, replay_alignment_loss
from personalize.strategies.minegan import INPUT_ENCODERS, MineGAN
from personalize.strategies.replay import SEEN, ReplayBuffer, ReplayPlugin

from personalize import Agent
from personalize.data.experience import WINDOW, Windows
from personalize.training import LoopConfig

SMALL = dict(iterations=4, batch_size=8)


def _state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _capture_learn(monkeypatch, cls) -> list:
    """Record the LearningContext each ``cls.learn`` call receives."""
    seen, original = [], cls.learn

    def learn(self, ctx):
        seen.append(ctx)
        return original(self, ctx)

    monkeypatch.setattr(cls, "learn", learn)
    return seen


# -- minegan -------------------------------------------------------------------------------


def test_minegan_stage1_leaves_generator_unchanged(tiny_agent, tiny_corpus, monkeypatch):
    stages = {}
    mine, adapt = MineGAN.mine, MineGAN.adapt

    def recording_mine(self, ctx, miner, bank, iterations):
        before, miner_before = _state(ctx.model.generator), _state(miner)
        loop = mine(self, ctx, miner, bank, iterations)
        stages["mine"] = (before, _state(ctx.model.generator), miner_before, _state(miner), loop)
        return loop

    def recording_adapt(self, ctx, miner, bank, iterations):
        loop = adapt(self, ctx, miner, bank, iterations)
        stages["adapt"] = (miner, ctx, loop)
        return loop

    monkeypatch.setattr(MineGAN, "mine", recording_mine)
    monkeypatch.setattr(MineGAN, "adapt", recording_adapt)
    before_all = _state(tiny_agent.model.generator)
    target = tiny_corpus.targets[0]
    tiny_agent.learn_speaker(target.name, target.train, strategy="minegan", holdout=0,
                             iterations=12, batch_size=4)  # fmt: skip

    g_before, g_after, m_before, m_after, loop1 = stages["mine"]
    assert _equal(g_before, g_after), "stage 1 changed the generator"
    assert any(not h["d_step"] for h in loop1.history), "stage 1 had no G step to test"
    assert not _equal(m_before, m_after), "stage 1 did not train the miner"
    # WGAN-GP and no L1: the critic reports its gradient penalty, G has no L_rec.
    history = loop1.history + stages["adapt"][2].history
    assert any("gp" in h for h in history if h["d_step"])
    assert all("rec" not in h for h in history)

    # Stage 2 trained the generator but not its input encoders.
    after_all = _state(tiny_agent.model.generator)
    for key, value in before_all.items():
        if key.startswith(INPUT_ENCODERS):
            assert torch.equal(value, after_all[key]), key
    assert not torch.equal(before_all["output.weight"], after_all["output.weight"])

    # Deterministic generation uses the miner's image of the mean latent.
    miner, ctx, _ = stages["adapt"]
    with torch.no_grad():
        mined = miner(torch.zeros(1, miner.net[0].in_features))[0]
    row = tiny_agent.registry.get(target.name).row
    assert torch.equal(tiny_agent.model.generator.latent.weight[row].cpu(), mined.cpu())
    assert torch.count_nonzero(tiny_agent.model.generator.latent.weight[:row]) == 0


def test_wgan_gp_loss_option_is_validated():
    assert LoopConfig(adversarial="wgan-gp").gp_weight == 10.0
    with pytest.raises(ValueError):
        LoopConfig(adversarial="hinge")


# -- replay --------------------------------------------------------------------------------


def _windows(n: int, value: float, text: bool = False) -> Windows:
    audio = np.full((n, 5, 3), value, np.float32)
    poses = np.full((n, 4, 52, 2), value, np.float32)
    audio[:, 0, 0] = poses[:, 0, 0, 0] = np.arange(n)  # window identity, in both halves
    return Windows(audio, poses, np.zeros((n, 4, 2), np.float32) if text else None)


def test_replay_buffer_never_exceeds_capacity_and_reports_bytes():
    buffer = ReplayBuffer({}, capacity=10, seed=0)
    for i, n in enumerate([6, 8, 20, 3]):
        buffer.add(f"s{i}", i + 1, _windows(n, float(i)))
        assert len(buffer) == min(10, buffer.seen) <= 10
        memory = buffer.memory()
        stored = sum(a.nbytes for m in memory.values() for a in m.tensors.values())
        assert buffer.nbytes == stored == sum(m.nbytes for m in memory.values())
        for m in memory.values():
            assert m.kind == "real data"
            assert len(m.tensors["audio"]) == len(m.tensors["poses"])
            # Every kept window is one the speaker offered, kept intact with its pose.
            pair = m.tensors["poses"][:, 0, 0, 0], m.tensors["audio"][:, 0, 0]
            np.testing.assert_array_equal(*pair)
            assert len(set(pair[1])) == len(pair[1])  # no window kept twice
    assert buffer.seen == 37
    assert sum(int(m.tensors[SEEN][0]) for m in buffer.memory().values()) == 37
    # The buffer is rebuilt from memory alone (what the agent stores) and keeps counting.
    again = ReplayBuffer(buffer.memory(), capacity=10, seed=0)
    assert again.seen == 37 and len(again) == 10
    smaller = ReplayBuffer(buffer.memory(), capacity=4, seed=0)
    assert len(smaller) == 4


def test_replay_buffer_unbounded_keeps_everything():
    buffer = ReplayBuffer({}, capacity=None)
    buffer.add("a", 1, _windows(5, 1.0, text=True))
    buffer.add("b", 2, _windows(7, 2.0, text=True))
    assert len(buffer) == 12
    assert set(buffer.memory()["a"].tensors) == {"audio", "poses", "text", SEEN}


def test_replay_reservoir_is_roughly_uniform():
    counts = np.zeros(2)
    for seed in range(200):
        buffer = ReplayBuffer({}, capacity=10, seed=seed)
        buffer.add("a", 1, _windows(10, 0.0))
        buffer.add("b", 2, _windows(30, 1.0))
        counts += [len(buffer.entries[k].tensors["audio"]) for k in ("a", "b")]
    share_a = counts[0] / counts.sum()
    assert abs(share_a - 0.25) < 0.05  # a offered 10 of the 40 windows seen


def test_replay_agent_memory_is_bounded_and_mixed_into_batches(
    tiny_agent, tiny_corpus, monkeypatch, tmp_path
):
    speakers = []
    draw = ReplayPlugin.draw

    def recording_draw(self, loop):
        batch = draw(self, loop)
        speakers.append((batch.speaker.cpu().numpy(), batch.adversarial.cpu().numpy(),
                         batch.current.cpu().numpy()))  # fmt: skip
        return batch

    monkeypatch.setattr(ReplayPlugin, "draw", recording_draw)
    first, second = tiny_corpus.targets[:2]
    tiny_agent.learn_speaker(first.name, first.train, strategy="replay", capacity=5, **SMALL)
    speakers.clear()
    report = tiny_agent.learn_speaker(second.name, second.train, strategy="replay", capacity=5,
                                      **SMALL)  # fmt: skip
    row1 = tiny_agent.registry.get(first.name).row
    row2 = tiny_agent.registry.get(second.name).row
    drawn = np.concatenate([s for s, _, _ in speakers])
    assert set(drawn) == {row1, row2}, "batches must mix new and buffer windows"
    assert all(adv.all() for _, adv, _ in speakers), "buffer rows count as real"
    for spk, _, current in speakers:  # ... but only the new speaker's rows are current
        np.testing.assert_array_equal(current, spk == row2)
    assert (drawn == row2).sum() == len(drawn) // 2  # 1/j of each batch with j = 2

    memory = tiny_agent.memory
    assert sum(len(m.tensors["audio"]) for m in memory.values()) <= 5
    for name in (first.name, second.name):
        record = tiny_agent.registry.get(name)
        stored = sum(a.nbytes for a in memory[name].tensors.values())
        assert record.memory_bytes == memory[name].nbytes == stored
        assert record.memory_kind == "real data"
    assert report.memory_bytes == sum(m.nbytes for m in memory.values())
    # The buffer survives a save/load round trip bit for bit.
    tiny_agent.save(tmp_path / "agent")
    loaded = Agent.load(tmp_path / "agent", device="cpu")
    for name, m in memory.items():
        for key, value in m.tensors.items():
            np.testing.assert_array_equal(loaded.memory[name].tensors[key], value)


# -- mergan-jtr ----------------------------------------------------------------------------


def test_mergan_jtr_pseudo_samples_come_from_frozen_previous(tiny_agent, tiny_corpus, monkeypatch):
    from personalize.training import LoopPlugin

    class Batches(LoopPlugin):
        def __init__(self):
            self.seen = []

        def after_iteration(self, loop):
            self.seen.append(loop.batch)

    spy = Batches()
    contexts = _capture_learn(monkeypatch, jtr_module.MerganJTR)
    before = _state(tiny_agent.model)
    target = tiny_corpus.targets[0]
    tiny_agent.learn_speaker(target.name, target.train, strategy="mergan-jtr", holdout=0,
                             plugins=[spy], **SMALL)  # fmt: skip

    (ctx,) = contexts
    assert len(spy.seen) == SMALL["iterations"]
    assert _equal(_state(ctx.previous), before), "the previous generator must stay frozen"
    assert not _equal(_state(ctx.model.generator), _state(ctx.previous.generator))
    new_audio = torch.from_numpy(ctx.experience.windows().audio)
    n_new = SMALL["batch_size"] // (1 + len(ctx.old_rows))
    for batch in spy.seen:
        pseudo = batch.select(batch.speaker != ctx.row)
        assert len(pseudo) == SMALL["batch_size"] - n_new
        assert set(pseudo.speaker.tolist()) <= set(ctx.old_rows)
        assert pseudo.adversarial.all()  # D and G treat pseudo pairs as real data ...
        assert not pseudo.current.any()  # ... but they are not the new speaker's rows
        assert batch.select(batch.speaker == ctx.row).current.all()
        with torch.no_grad():
            expected = ctx.previous.generator(pseudo.audio, pseudo.speaker, pseudo.text)[0]
        torch.testing.assert_close(pseudo.target, expected, rtol=1e-4, atol=1e-5)
        for audio in pseudo.audio:  # the new speaker's inputs
            assert bool((new_audio == audio).flatten(1).all(1).any())


# -- mergan-ra -----------------------------------------------------------------------------


def test_replay_alignment_loss_zero_for_equal_generators(tiny_agent, tiny_corpus):
    model = tiny_agent.model
    clone = model.clone()
    windows = tiny_corpus.targets[0].train.windows()
    audio = torch.from_numpy(windows.audio[:4])
    rows = torch.zeros(4, dtype=torch.long)
    noise = torch.randn(4, model.config.noise_dim)
    loss = replay_alignment_loss(model.generator, clone.generator, audio, rows, None, noise)
    assert float(loss.detach()) == 0.0
    with torch.no_grad():
        clone.generator.output.bias.add_(0.1)
    loss = replay_alignment_loss(model.generator, clone.generator, audio, rows, None, noise)
    assert float(loss.detach()) == pytest.approx(0.01, rel=1e-3)
    loss.backward()
    assert model.generator.output.bias.grad is not None
    assert clone.generator.output.bias.grad is None


def test_mergan_ra_adds_alignment_term_and_d_sees_only_new_speaker(
    tiny_agent, tiny_corpus, monkeypatch
):
    contexts = _capture_learn(monkeypatch, MerganRA)
    target = tiny_corpus.targets[0]
    report = tiny_agent.learn_speaker(target.name, target.train, strategy="mergan-ra", holdout=0,
                                      iterations=8, batch_size=4, ra_weight=2.0)  # fmt: skip
    g_steps = [h for h in report.history if not h["d_step"]]
    assert g_steps and all("ra" in h for h in g_steps)
    assert contexts[0].old_rows == [0]
    assert report.config["ra_weight"] == 2.0


# -- joint ---------------------------------------------------------------------------------


def test_joint_trains_on_every_remembered_speaker(tiny_agent, tiny_corpus, monkeypatch):
    drawn = []
    mix = joint_module.per_speaker_mix

    def recording_mix(banks, batch_size):
        draw = mix(banks, batch_size)

        def wrapped(loop):
            batch = draw(loop)
            drawn.append(batch.speaker.cpu().numpy())
            return batch

        return wrapped

    monkeypatch.setattr(joint_module, "per_speaker_mix", recording_mix)
    first, second = tiny_corpus.targets[:2]
    tiny_agent.learn_speaker(first.name, first.train, strategy="joint", **SMALL)
    drawn.clear()
    tiny_agent.learn_speaker(second.name, second.train, strategy="joint", iterations=8,
                             batch_size=16)  # fmt: skip
    rows = {tiny_agent.registry.get(t.name).row for t in (first, second)}
    assert set(np.concatenate(drawn)) == rows

    for target in (first, second):
        record = tiny_agent.registry.get(target.name)
        kept = tiny_agent.memory[target.name]
        assert record.memory_kind == kept.kind == "real data"
        assert record.memory_bytes == kept.nbytes > 0
        assert kept.tensors["poses"].shape[1:] == (WINDOW, 52, 2)
    # It stores the real data it trained on: the training split's non-overlapping windows.
    train, _ = second.train.split(0.2, seed=0)
    np.testing.assert_array_equal(
        tiny_agent.memory[second.name].tensors["poses"], train.windows(hop=WINDOW).poses
    )
