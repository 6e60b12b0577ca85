"""The frozen-encoder feature cache and once-per-run pseudo targets: same values, less work."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from personalize.strategies.base import Strategy

from personalize.batching import WindowBank
from personalize.errors import ConfigError
from personalize.training import GanLoop, LoopConfig, LoopPlugin

FAST = dict(iterations=12, shift_steps=5, batch_size=8)


class _Batches(LoopPlugin):
    def __init__(self):
        self.seen = []

    def after_iteration(self, loop):
        self.seen.append(loop.batch)


def _bank(agent, corpus, cache: bool) -> WindowBank:
    windows = corpus.targets[0].train.subset(minutes=1, seed=0).windows()
    model = agent.model
    bank = WindowBank(windows, agent.stats, 0, model.mode_centers.numpy())
    if cache:
        bank.cache_audio_features(model.generator)
    return bank


def test_cached_audio_features_give_the_same_generation(tiny_agent, tiny_corpus):
    bank = _bank(tiny_agent, tiny_corpus, cache=True)
    batch = bank.all()
    gen = tiny_agent.model.generator.eval()
    with torch.no_grad():
        plain = gen(batch.audio, batch.speaker)[0]
        cached = gen(batch.audio, batch.speaker, audio_features=batch.audio_features)[0]
    torch.testing.assert_close(cached, plain, rtol=1e-5, atol=1e-5)
    assert batch.audio_features.shape == (len(bank), gen.config.hidden, gen.config.window)


def test_mismatched_audio_features_are_refused(tiny_agent, tiny_corpus):
    batch = _bank(tiny_agent, tiny_corpus, cache=True).all()
    with pytest.raises(ValueError, match="audio_features"):
        tiny_agent.model.generator(
            batch.audio, batch.speaker, audio_features=batch.audio_features[:2]
        )


def test_loop_refuses_cached_features_when_the_encoder_trains(tiny_agent, tiny_corpus):
    bank = _bank(tiny_agent, tiny_corpus, cache=True)
    loop = GanLoop(tiny_agent.model, LoopConfig(iterations=2, batch_size=4),
                   lambda loop: bank.sample(4, loop.sampler))  # fmt: skip
    with pytest.raises(ConfigError, match="encoder is being trained"):
        loop.train()


@pytest.mark.parametrize("strategy", ["diffgan", "adapter"])
def test_encoder_cache_changes_nothing_learned(tiny_agent, tiny_corpus, monkeypatch, strategy):
    """The same run with and without the cache ends with the same weights (float rounding)."""
    target = tiny_corpus.targets[0]
    exp = target.train.subset(minutes=1, seed=0)
    settings = dict(FAST) if strategy == "diffgan" else dict(iterations=12, batch_size=8)
    cached_agent, plain_agent = copy.deepcopy(tiny_agent), copy.deepcopy(tiny_agent)
    spy = _Batches()
    cached_agent.learn_speaker(target.name, exp, strategy=strategy, holdout=0, plugins=[spy],
                               **settings)  # fmt: skip
    assert all(b.audio_features is not None for b in spy.seen)
    monkeypatch.setattr(Strategy, "cache_encoder_features", lambda self, ctx, *banks: False)
    monkeypatch.setattr(WindowBank, "cache_audio_features", lambda self, generator: None)
    plain_agent.learn_speaker(target.name, exp, strategy=strategy, holdout=0, **settings)
    cached = cached_agent.model.generator.state_dict()
    plain = plain_agent.model.generator.state_dict()
    for name in plain:
        torch.testing.assert_close(cached[name], plain[name], rtol=1e-3, atol=1e-4, msg=name)


def test_strategies_that_train_the_encoder_do_not_cache(tiny_agent, tiny_corpus):
    spy = _Batches()
    target = tiny_corpus.targets[0]
    tiny_agent.learn_speaker(target.name, target.train.subset(minutes=1, seed=0),
                             strategy="finetune", holdout=0, plugins=[spy], iterations=4,
                             batch_size=8)  # fmt: skip
    assert all(b.audio_features is None for b in spy.seen)


def test_cdiffgan_reminiscences_carry_pseudo_targets_and_cached_features(tiny_agent, tiny_corpus):
    first, second = tiny_corpus.targets[0], tiny_corpus.targets[1]
    tiny_agent.learn_speaker(first.name, first.train.subset(minutes=1, seed=0),
                             strategy="cdiffgan", holdout=0, **FAST)  # fmt: skip
    previous = copy.deepcopy(tiny_agent.model).eval()
    spy = _Batches()
    tiny_agent.learn_speaker(second.name, second.train.subset(minutes=1, seed=0),
                             strategy="cdiffgan", holdout=0, plugins=[spy], **FAST)  # fmt: skip
    for batch in spy.seen:
        old = batch.select(~batch.current)
        assert len(old) and old.audio_features is not None
        with torch.no_grad():
            expected = previous.generator(old.audio, old.speaker, old.text)[0]
            features = previous.generator.encode_audio(old.audio)
        torch.testing.assert_close(old.target, expected, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(old.audio_features, features, rtol=1e-4, atol=1e-5)


def test_source_inputs_kept_at_pretraining_are_rehearsed_by_cdiffgan(tiny_corpus, tmp_path):
    from personalize import Agent

    source = tiny_corpus.source
    agent = Agent.pretrain(source.train, iterations=4, seed=0, device="cpu",
                           keep_inputs_minutes=1.0)  # fmt: skip
    kept = agent.memory[source.name]
    assert kept.kind == "inputs" and set(kept.tensors) == {"audio"}  # never poses
    assert len(kept.tensors["audio"]) == int(60 * 15 // 64)
    assert agent.registry.get(source.name).memory_bytes == kept.nbytes
    agent.save(tmp_path / "agent")
    agent = Agent.load(tmp_path / "agent", device="cpu")
    np.testing.assert_array_equal(agent.memory[source.name].tensors["audio"], kept.tensors["audio"])
    spy = _Batches()
    target = tiny_corpus.targets[0]
    agent.learn_speaker(target.name, target.train.subset(minutes=1, seed=0), strategy="cdiffgan",
                        holdout=0, plugins=[spy], **FAST)  # fmt: skip
    for batch in spy.seen:
        assert int((batch.speaker == 0).sum()) == FAST["batch_size"] // 2  # j = 2
        assert not bool(batch.current[batch.speaker == 0].any())
        assert not bool(batch.adversarial[batch.speaker == 0].any())
    assert source.name in agent.memory  # still kept after learning


def test_two_minutes_of_source_inputs_are_kept_by_default(tiny_corpus):
    from personalize import Agent
    from personalize.agent import SOURCE_KEEP_INPUTS_MINUTES

    assert SOURCE_KEEP_INPUTS_MINUTES == 2.0
    source = tiny_corpus.source  # 4 minutes: a 2-minute subset is kept
    agent = Agent.pretrain(source.train, iterations=2, seed=0, device="cpu")
    kept = agent.memory[source.name]
    assert kept.kind == "inputs" and len(kept.tensors["audio"]) == 28  # 2 min of windows
    short = source.train.subset(minutes=1, seed=0)  # less than 2 minutes: all of it is kept
    agent = Agent.pretrain(short, iterations=2, seed=0, device="cpu")
    assert len(agent.memory[source.name].tensors["audio"]) == short.num_windows(hop=64) == 14
    none = Agent.pretrain(short, iterations=2, seed=0, device="cpu", keep_inputs_minutes=0)
    assert none.memory == {} and none.registry.get(source.name).memory_kind == "nothing"
    for bad in (-1, float("nan")):
        with pytest.raises(ConfigError, match="keep_inputs_minutes"):
            Agent.pretrain([], keep_inputs_minutes=bad)
