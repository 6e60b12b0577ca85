"""Parallel learning of adapter speakers: worker processes and a 2-rank torchrun job."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from personalize import Agent, synthetic
from personalize.data.speaker_dir import load_speaker
from personalize.packs import add_speakers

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
    path = tmp_path_factory.mktemp("seq") / "agent"
    shutil.copytree(tiny_agent_dir, path)
    agent = Agent.load(path, device="cpu")
    for name in sorted(p.name for p in data_dir.iterdir() if p.is_dir()):
        agent.learn_speaker(name, load_speaker(data_dir, name, "train"), strategy="adapter",
                            **SETTINGS)  # fmt: skip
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


def test_a_failed_pack_merges_nothing(tiny_agent_dir, data_dir, tmp_path):
    from personalize.errors import ConfigError

    path = tmp_path / "agent"
    shutil.copytree(tiny_agent_dir, path)
    agent = Agent.load(path, device="cpu")
    agent.learn_speaker("maher", load_speaker(data_dir, "maher", "train"), strategy="adapter",
                        **SETTINGS)  # fmt: skip
    before = Agent.load(path).version
    with pytest.raises(ConfigError, match="already exists"):
        add_speakers(path, data_dir, workers=1, **SETTINGS)  # maher exists already
    after = Agent.load(path, device="cpu")
    assert after.version == before and [s.name for s in after.speakers][-1] == "maher"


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
    assert _registry(Agent.load(path, device="cpu")) == sequential
