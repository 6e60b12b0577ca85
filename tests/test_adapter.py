"""The ``adapter`` strategy and speaker packs (zero forgetting by construction)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from personalize.errors import AgentStorageError, ConfigError
from personalize.model.adapters import SpeakerAdapter, base_fingerprint

FAST = dict(iterations=12)


def _audio(corpus, i=0):
    clip = corpus.targets[i].test.clips[0]
    return clip.audio


def test_learning_an_adapter_speaker_leaves_every_earlier_speaker_bit_identical(
    tiny_agent, tiny_corpus
):
    t0, t1 = tiny_corpus.targets[:2]
    tiny_agent.learn_speaker(t0.name, t0.train.subset(minutes=1), strategy="finetune",
                             iterations=6)  # fmt: skip
    features = _audio(tiny_corpus)
    earlier = [s.name for s in tiny_agent.speakers]
    before = {n: tiny_agent.generate(features=features, speaker=n) for n in earlier}
    shared = copy.deepcopy(tiny_agent.model.state_dict())
    report = tiny_agent.learn_speaker(t1.name, t1.train.subset(minutes=1), strategy="adapter",
                                      **FAST)  # fmt: skip
    for name in earlier:
        assert np.array_equal(tiny_agent.generate(features=features, speaker=name), before[name])
    state = tiny_agent.model.state_dict()
    for key, value in shared.items():
        if key.startswith(("generator.style.", "generator.latent.", "style_encoder.classify.")):
            assert torch.equal(state[key][: len(value)], value)  # tables only grew
        else:
            assert torch.equal(state[key], value), key  # D and P are restored too
    record = tiny_agent.registry.get(t1.name)
    assert record.strategy == "adapter" and 0 < record.adapter_bytes <= 100_000
    assert report.metrics and "pck" in report.metrics
    assert not np.array_equal(
        tiny_agent.generate(features=features, speaker=t1.name), before[earlier[0]]
    )


def test_a_pack_moves_a_speaker_between_agents_of_the_same_base(
    tiny_agent, tiny_agent_session, tiny_corpus, tmp_path
):
    target = tiny_corpus.targets[1]
    tiny_agent.learn_speaker(target.name, target.train.subset(minutes=1), strategy="adapter",
                             license="consented for tests", **FAST)  # fmt: skip
    pack = tiny_agent.export_speaker(target.name, tmp_path / "maher.safetensors")
    assert pack.stat().st_size <= 100_000
    fresh = copy.deepcopy(tiny_agent_session)
    record = fresh.import_speaker(pack)
    assert record.license == "consented for tests"
    features = _audio(tiny_corpus, 1)
    assert np.array_equal(
        fresh.generate(features=features, speaker=target.name),
        tiny_agent.generate(features=features, speaker=target.name),
    )
    # Saved and loaded, the imported speaker still generates identically.
    fresh.save(tmp_path / "agent")
    from personalize import Agent

    again = Agent.load(tmp_path / "agent", device="cpu")
    assert np.array_equal(
        again.generate(features=features, speaker=target.name),
        fresh.generate(features=features, speaker=target.name),
    )
    with pytest.raises(ConfigError, match="already exists"):
        fresh.import_speaker(pack)


def test_a_pack_for_another_base_is_refused(tiny_agent, tiny_agent_session, tiny_corpus,
                                            tmp_path):  # fmt: skip
    target = tiny_corpus.targets[1]
    tiny_agent.learn_speaker(target.name, target.train.subset(minutes=1), strategy="adapter",
                             **FAST)  # fmt: skip
    pack = tiny_agent.export_speaker(target.name, tmp_path / "p.safetensors")
    other = copy.deepcopy(tiny_agent_session)
    t0 = tiny_corpus.targets[0]
    other.learn_speaker(t0.name, t0.train.subset(minutes=1), strategy="finetune", iterations=4)
    assert base_fingerprint(other.model.generator) != base_fingerprint(tiny_agent.model.generator)
    version = other.version
    with pytest.raises(ConfigError, match="another base model"):
        other.import_speaker(pack)
    assert other.version == version and target.name not in other.registry
    (tmp_path / "junk.safetensors").write_bytes(b"not a pack")
    with pytest.raises(AgentStorageError, match="not a safetensors"):
        other.import_speaker(tmp_path / "junk.safetensors")


def test_only_adapter_speakers_can_be_exported(tiny_agent, tmp_path):
    with pytest.raises(ConfigError, match="only speakers learned with strategy='adapter'"):
        tiny_agent.export_speaker(tiny_agent.speakers[0].name, tmp_path / "x.safetensors")


def test_blending_two_adapter_speakers_interpolates_exactly(tiny_agent, tiny_corpus):
    a, b = tiny_corpus.targets[:2]
    for t in (a, b):
        tiny_agent.learn_speaker(t.name, t.train.subset(minutes=1), strategy="adapter", **FAST)
    features = _audio(tiny_corpus)
    tiny_agent.blend_speakers("mix0", a.name, b.name, 0.0)
    tiny_agent.blend_speakers("mix1", a.name, b.name, 1.0)
    tiny_agent.blend_speakers("half", a.name, b.name, 0.5)
    gen = {n: tiny_agent.generate(features=features, speaker=n)
           for n in (a.name, b.name, "mix0", "mix1", "half")}  # fmt: skip
    np.testing.assert_allclose(gen["mix0"], gen[a.name], atol=1e-3)
    np.testing.assert_allclose(gen["mix1"], gen[b.name], atol=1e-3)
    assert not np.allclose(gen["half"], gen[a.name], atol=1e-3)
    with pytest.raises(ConfigError, match="in \\[0, 1\\]"):
        tiny_agent.blend_speakers("bad", a.name, b.name, 1.5)


def test_adapter_starts_as_the_identity(tiny_agent):
    gen = tiny_agent.model.generator
    adapter = SpeakerAdapter(gen, row=0, rank=4)
    merged = adapter.merged(gen)
    params = dict(gen.named_parameters())
    for name in adapter.targets:
        assert torch.equal(merged[name], params[name])
