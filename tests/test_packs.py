"""Parallel learning of adapter speakers (worker processes, a 2-rank torchrun job) and the
speaker-pack format they exchange."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest
import torch

from personalize import Agent, parallel, synthetic
from personalize.data.speaker_dir import load_speaker
from personalize.errors import AgentStorageError, ConfigError
from personalize.parallel import add_speakers

SETTINGS = dict(iterations=4, seed=0)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    corpus = synthetic.make_corpus(seed=0, source_minutes=4.0, target_minutes=2.5,
                                   test_minutes=1.0)  # fmt: skip
    out = tmp_path_factory.mktemp("data") / "corpus"
    synthetic.write_corpus(corpus, out)
    shutil.rmtree(out / corpus.source.name)  # only the four targets are to be learned
    return out


def _registry(agent: Agent) -> list[dict]:
    keep = ("name", "row", "strategy", "strategy_config", "data_seconds", "adapter_bytes")
    return [{k: getattr(s, k) for k in keep} | {"pck": round(s.metrics.get("pck", -1), 4)}
            for s in agent.speakers]  # fmt: skip


@pytest.fixture(scope="module")
def sequential(tiny_agent_dir, data_dir, tmp_path_factory):
    """The registry of learning every speaker in one process, at one thread: the workers and
    torchrun ranks run at one thread each, and the thread count changes the float arithmetic
    (a PCK in the 4th decimal at lr 6e-3), so the comparison is made at equal arithmetic."""
    path = tmp_path_factory.mktemp("seq") / "agent"
    shutil.copytree(tiny_agent_dir, path)
    agent = Agent.load(path, device="cpu")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for name in sorted(p.name for p in data_dir.iterdir() if p.is_dir()):
            agent.learn_speaker(name, load_speaker(data_dir, name, "train"), strategy="adapter",
                                **SETTINGS)  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    return _registry(agent)


def test_two_workers_give_the_sequential_registry(tiny_agent_dir, data_dir, sequential, tmp_path):
    path = tmp_path / "agent"
    shutil.copytree(tiny_agent_dir, path)
    version = Agent.load(path).version
    records = add_speakers(path, data_dir, workers=2, **SETTINGS)
    assert [r.name for r in records] == ["chemistry", "maher", "oliver", "ytch_prof"]
    agent = Agent.load(path, device="cpu")
    assert agent.version == version + 1  # one merge: all speakers or none
    assert _registry(agent) == sequential


def test_known_speakers_are_refused_before_any_training(
    tiny_agent_dir, data_dir, tmp_path, monkeypatch, capsys
):
    path = tmp_path / "agent"
    shutil.copytree(tiny_agent_dir, path)
    agent = Agent.load(path, device="cpu")
    agent.learn_speaker("maher", load_speaker(data_dir, "maher", "train"), strategy="adapter",
                        **SETTINGS)  # fmt: skip
    before = Agent.load(path).version

    def no_training(job):
        raise AssertionError(f"trained {job.speaker} although maher is known")

    monkeypatch.setattr(parallel, "learn_pack", no_training)
    with pytest.raises(ConfigError, match="already knows maher; nothing was learned"):
        add_speakers(path, data_dir, workers=1, **SETTINGS)
    capsys.readouterr()
    code = parallel.main([str(path), "--data", str(data_dir), "--packs", str(tmp_path / "p"),
                          "--merge"])  # fmt: skip
    assert code == 1  # one line, as in `personalize`: no traceback
    assert capsys.readouterr().err == "error: the agent already knows maher; nothing was learned\n"
    after = Agent.load(path, device="cpu")
    assert after.version == before and [s.name for s in after.speakers][-1] == "maher"


def test_a_failed_pack_merges_nothing(tiny_agent_dir, data_dir, tmp_path, monkeypatch):
    path = tmp_path / "agent"
    shutil.copytree(tiny_agent_dir, path)
    before = Agent.load(path).version
    real = parallel.learn_pack

    def second_one_breaks(job):
        if job.speaker == "chemistry":
            return real(job)
        (tmp_path / "broken.safetensors").write_bytes(b"not a pack")
        return str(tmp_path / "broken.safetensors")

    monkeypatch.setattr(parallel, "learn_pack", second_one_breaks)
    with pytest.raises(AgentStorageError, match="broken.safetensors"):
        add_speakers(path, data_dir, workers=1, speakers=["chemistry", "maher"], **SETTINGS)
    after = Agent.load(path, device="cpu")
    assert after.version == before and len(after.speakers) == 1


def test_the_pack_format_and_its_old_import_path(tiny_agent, tiny_agent_dir, tiny_corpus, tmp_path):
    from personalize import packs

    target = tiny_corpus.targets[0]
    tiny_agent.learn_speaker(target.name, target.train.subset(minutes=1), strategy="adapter",
                             license="test", **SETTINGS)  # fmt: skip
    pack = tiny_agent.export_speaker(target.name, tmp_path / "p.safetensors")
    card, tensors = packs.read_pack(pack)
    assert card.speaker == target.name and card.license == "test" and "style" in tensors
    # Imports are one transaction: a refused commit leaves the agent in memory as it was.
    shutil.copytree(tiny_agent_dir, tmp_path / "agent")
    fresh = Agent.load(tmp_path / "agent", device="cpu")
    writer = Agent.load(tmp_path / "agent", device="cpu")
    writer.rollback(1)
    names, rows = fresh.registry.names(), fresh.model.num_speakers
    with pytest.raises(AgentStorageError, match="changed on disk"):
        fresh.import_speakers([pack])
    assert fresh.registry.names() == names and fresh.model.num_speakers == rows
    assert fresh.adapters == {}
    # The fingerprint check (one for both import paths) names both fingerprints.
    other = Agent.load(tmp_path / "agent", device="cpu")
    shared = next(p for n, p in other.model.generator.named_parameters() if n.startswith("output"))
    shared.data += 1.0  # another base: the shared weights differ
    for call in (lambda: other.import_speaker(pack), lambda: other.import_speakers([pack])):
        with pytest.raises(ConfigError, match=f"another base model .*{card.base_fingerprint[:12]}"):
            call()
    with pytest.deprecated_call():
        from personalize.packs import add_speakers as old
    assert old is add_speakers


@pytest.mark.slow
def test_a_two_rank_torchrun_job_makes_the_same_packs(
    tiny_agent_dir, data_dir, sequential, tmp_path
):
    path = tmp_path / "agent"
    shutil.copytree(tiny_agent_dir, path)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
        "-m", "personalize.packs", str(path), "--data", str(data_dir),
        "--packs", str(tmp_path / "packs"), "--iterations", "4", "--merge",
    ]  # fmt: skip
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "merged 4 speakers" in done.stdout
    # Everything equal but the learned PCK, which may differ in its 4th decimal: a torchrun rank
    # does not run the same float arithmetic as a learn inside this process, even at one thread
    # each (maher: 0.2516 against 0.2517 at lr 6e-3, 4 iterations).
    got = _registry(Agent.load(path, device="cpu"))
    assert [{**r, "pck": None} for r in got] == [{**r, "pck": None} for r in sequential]
    assert [r["pck"] for r in got] == pytest.approx([r["pck"] for r in sequential], abs=1e-3)


def test_a_pack_of_a_newer_format_is_refused_with_its_version(tiny_agent, tmp_path):
    from personalize import packs
    from personalize.model.adapters import SpeakerAdapter

    gen = tiny_agent.model.generator
    adapter = SpeakerAdapter(gen, row=0, rank=2, shifts=["output"])
    card = packs.SpeakerCard(speaker="x", base_fingerprint="f", rank=2, blocks=adapter.blocks,
                             alpha=1.0, format_version=packs.PACK_FORMAT_VERSION + 1)  # fmt: skip
    path = packs.write_pack(tmp_path / "new.safetensors", card, adapter)
    with pytest.raises(AgentStorageError, match=f"version {packs.PACK_FORMAT_VERSION + 1} "):
        packs.read_pack(path)
