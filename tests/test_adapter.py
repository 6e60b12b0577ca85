"""The ``adapter`` strategy and speaker packs (zero forgetting by construction)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from personalize.errors import AgentStorageError, ConfigError
from personalize.model.adapters import AdaptedGenerator, SpeakerAdapter, base_fingerprint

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
    # Its scores are the exporting agent's, measured when it learned the speaker.
    assert record.scored == tiny_agent.registry.get(target.name).learned_at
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


SHIFTS = ["encoder", "fuse", "unet", "cluster", "decoder.0", "decoder.3", "output"]


def test_a_zero_adapter_with_shift_deltas_is_exactly_the_base_model(tiny_agent, tiny_corpus):
    gen = tiny_agent.model.generator.eval()
    adapter = SpeakerAdapter(gen, row=0, rank=4, shifts=SHIFTS)
    assert any(n.startswith("encoder.") for n in adapter.shift_targets)
    assert any(".norm." in n for n in adapter.shift_targets)  # GroupNorm scale and shift
    merged = adapter.merged(gen)
    params = dict(gen.named_parameters())
    for name in adapter.targets + adapter.shift_targets:
        assert torch.equal(merged[name], params[name]), name
    window = gen.config.audio_window
    audio = torch.from_numpy(np.array(_audio(tiny_corpus)[:window])[None])
    speaker = torch.zeros(1, dtype=torch.long)
    with torch.no_grad():
        base, _ = gen(audio, speaker)
        adapted, _ = AdaptedGenerator(gen, adapter)(audio, speaker)
    assert torch.equal(base, adapted)


def test_shift_deltas_leave_old_speakers_bit_identical_and_travel_in_packs(
    tiny_agent, tiny_agent_session, tiny_corpus, tmp_path
):
    from personalize import Agent, packs

    t0, t1 = tiny_corpus.targets[:2]
    # A LoRA-only adapter, as every adapter was before issue 16.
    tiny_agent.learn_speaker(t0.name, t0.train.subset(minutes=1), strategy="adapter",
                             shifts=[], **FAST)  # fmt: skip
    features = _audio(tiny_corpus)
    earlier = [s.name for s in tiny_agent.speakers]
    before = {n: tiny_agent.generate(features=features, speaker=n) for n in earlier}
    tiny_agent.learn_speaker(t1.name, t1.train.subset(minutes=1), strategy="adapter",
                             shifts=SHIFTS, schedule="cosine", **FAST)  # fmt: skip
    for name in earlier:
        assert np.array_equal(tiny_agent.generate(features=features, speaker=name), before[name])
    adapter = tiny_agent.adapters[t1.name]
    assert any(float(v.abs().sum()) > 0 for v in adapter.shift.values())  # they were learned
    assert not tiny_agent.adapters[t0.name].shift_targets
    # Both kinds of pack round-trip; the card says which format it is.
    fresh = copy.deepcopy(tiny_agent_session)
    for t, version in ((t0, 1), (t1, 2)):
        pack = tiny_agent.export_speaker(t.name, tmp_path / f"{t.name}.safetensors")
        card, tensors = packs.read_pack(pack)
        assert card.format_version == version
        assert any(k.startswith("shift.") for k in tensors) == (version == 2)
        fresh.import_speaker(pack)
        assert np.array_equal(
            fresh.generate(features=features, speaker=t.name),
            tiny_agent.generate(features=features, speaker=t.name),
        )
    tiny_agent.save(tmp_path / "agent")
    again = Agent.load(tmp_path / "agent", device="cpu")
    for name in (t0.name, t1.name):
        assert np.array_equal(
            again.generate(features=features, speaker=name),
            tiny_agent.generate(features=features, speaker=name),
        )
    # Blends mix the shifts too, exactly at the ends.
    t2 = tiny_corpus.targets[2]
    tiny_agent.learn_speaker(t2.name, t2.train.subset(minutes=1), strategy="adapter",
                             shifts=SHIFTS, **FAST)  # fmt: skip
    tiny_agent.blend_speakers("mix1", t1.name, t2.name, 0.0)
    np.testing.assert_allclose(
        tiny_agent.generate(features=features, speaker="mix1"),
        tiny_agent.generate(features=features, speaker=t1.name),
        atol=1e-3,
    )
    with pytest.raises(ConfigError, match="same shifted parameters"):
        tiny_agent.blend_speakers("mix2", t0.name, t1.name, 0.5)


def test_adapter_tensors_that_shift_unknown_parameters_are_refused(tiny_agent):
    gen = tiny_agent.model.generator
    tensors = SpeakerAdapter(gen, row=0, rank=4, shifts=["output"]).tensors()
    tensors["shift.nowhere__bias"] = torch.zeros(3)
    with pytest.raises(ConfigError, match="shift parameters the model lacks"):
        SpeakerAdapter.from_tensors(gen, 0, tensors, 4, ["output"], 1.0)
    with pytest.raises(ConfigError, match="no bias or norm parameter"):
        SpeakerAdapter(gen, row=0, rank=4, shifts=["style"])


def test_a_warm_start_begins_from_the_known_adapter_that_fits_the_new_data(tiny_agent, tiny_corpus):
    from personalize.strategies.adapter import warm_start

    from personalize.batching import WindowBank

    t0, t1 = tiny_corpus.targets[:2]
    data = t0.train.subset(minutes=1)
    tiny_agent.learn_speaker(t0.name, data, strategy="adapter", **FAST)
    known = dict(tiny_agent.adapters)
    before = {k: v.detach().clone() for k, v in known[t0.name].tensors().items()}
    gen = tiny_agent.model.generator
    centers = tiny_agent.model.mode_centers.cpu().numpy()
    # The very data t0 was learned from: its adapter fits better than the plain base.
    bank = WindowBank(data.windows(), tiny_agent.stats, 0, centers)
    fresh = SpeakerAdapter(gen, row=0, rank=known[t0.name].rank)
    assert warm_start(fresh, gen, bank, known) == t0.name
    for name, value in fresh.tensors().items():
        assert torch.equal(value, before[name]), name  # the deltas and style were copied
    # Copying never writes the known adapter, and other layouts do not qualify.
    assert all(torch.equal(v, before[k]) for k, v in known[t0.name].tensors().items())
    other = SpeakerAdapter(gen, row=0, rank=known[t0.name].rank + 1)
    assert warm_start(other, gen, bank, known) is None
    # Through the strategy: earlier speakers stay bit-identical.
    features = _audio(tiny_corpus)
    old = tiny_agent.generate(features=features, speaker=t0.name)
    tiny_agent.learn_speaker(t1.name, t1.train.subset(minutes=1), strategy="adapter",
                             warm_start=True, **FAST)  # fmt: skip
    assert np.array_equal(tiny_agent.generate(features=features, speaker=t0.name), old)


def test_layout_difference_names_what_differs(tiny_agent):
    gen = tiny_agent.model.generator
    base = SpeakerAdapter(gen, row=0, rank=2, shifts=["output"])
    assert base.layout_difference(SpeakerAdapter(gen, row=0, rank=2, shifts=["output"])) is None
    assert base.layout_difference(SpeakerAdapter(gen, row=0, rank=3, shifts=["output"])) == "rank"
    assert base.layout_difference(SpeakerAdapter(gen, row=0, rank=2)) == "shifted parameters"
    other_alpha = SpeakerAdapter(gen, row=0, rank=2, alpha=2.0, shifts=["output"])
    assert base.layout_difference(other_alpha) == "low-rank blocks and alpha"


def _id_logits_and_gradient(model, row: int, seed: int = 0):
    """P's logits for a batch of pose windows, and L_id's gradient (speaker ``row``) on them."""
    from personalize.training import id_loss

    gen = torch.Generator().manual_seed(seed)
    poses = torch.randn(4, 64, model.config.pose_dim, generator=gen).requires_grad_(True)
    logits = model.style_encoder(poses)
    id_loss(logits, torch.full((4,), row, dtype=torch.long)).backward()
    return logits.detach(), poses.grad


def test_l_id_is_flat_for_a_new_speaker_of_a_one_speaker_source(tiny_agent):
    # P's output for a new speaker starts as the mean of the known speakers' outputs; with one
    # source speaker the two logits are equal, so L_id is the constant log 2 (its gradient is
    # zero up to floating-point rounding, which depends on the kernels).
    model = tiny_agent.model.clone()
    row = model.add_speaker("mean")
    logits, grad = _id_logits_and_gradient(model, row)
    assert torch.equal(logits[:, 0], logits[:, 1])
    assert float(grad.abs().max()) < 1e-6


def test_l_id_covers_only_speakers_the_style_encoder_has_learned(tiny_corpus):
    from personalize import Agent

    # Two source speakers: pretraining batches hold both, so P learns them and L_id is on
    # from P's first step; a new speaker's L_id is then no longer flat.
    two = [tiny_corpus.source.train, tiny_corpus.targets[3].train]
    agent = Agent.pretrain(two, iterations=20, seed=0, device="cpu", keep_inputs_minutes=0)
    history = agent.pretrain_result.history
    first_d = next(i for i, step in enumerate(history) if "style_encoder" in step)
    assert all("id" in step for step in history[first_d:] if "rec" in step)
    probe = agent.model.clone()
    logits, grad = _id_logits_and_gradient(probe, probe.add_speaker("mean"))
    assert not torch.equal(logits[:, 0], logits[:, 1]) and float(grad.abs().max()) > 1e-4

    # An adapter's batches hold its speaker alone: P never learns it, so at the default
    # weight (1) L_id never pulls the new speaker towards where no known speaker is.
    subset = tiny_corpus.targets[0].train.subset(minutes=1, seed=0)
    report = agent.learn_speaker("oliver", subset, strategy="adapter", seed=0, **FAST)
    assert report.config["id_weight"] == 1.0
    assert report.history and not any("id" in step for step in report.history)


def test_decay_to_start_at_its_full_rate_keeps_the_adapter_at_the_source(tiny_agent, tiny_corpus):
    """``weight_decay`` reaches the loop: at lr · rate = 1 every G step ends back at the start,
    so the low-rank and shift deltas are zero again after the learn (exactly: 0.5 · 2 = 1)."""
    target = tiny_corpus.targets[0]
    tiny_agent.learn_speaker(target.name, target.train.subset(minutes=1), strategy="adapter",
                             lr=0.5, weight_decay=2.0, **FAST)  # fmt: skip
    adapter = tiny_agent.adapters[target.name]
    assert adapter.up and adapter.shift
    for delta in [*adapter.up.values(), *adapter.shift.values()]:
        assert torch.count_nonzero(delta) == 0
    with pytest.raises(ConfigError, match="weight_decay"):
        tiny_agent.learn_speaker(target.name, target.train, strategy="adapter", weight_decay=-1)
