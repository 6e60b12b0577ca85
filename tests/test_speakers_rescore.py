"""When a speaker's scores were measured, and ``personalize speakers --rescore`` (issue 17)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from personalize.cli import app
from personalize.registry import SpeakerRecord

runner = CliRunner()

CORPUS = dict(seed=0, source_minutes=1.0, target_minutes=2.5, test_minutes=1.0, num_targets=1)


def invoke(*args: object):
    """``personalize ARGS`` through the CliRunner."""
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def corpus():
    """A small seeded corpus: lec_cosmic (source) and oliver."""
    from personalize import synthetic

    return synthetic.make_corpus(**CORPUS)


@pytest.fixture(scope="module")
def data_dir(corpus, tmp_path_factory) -> Path:
    """The corpus as speaker folders (train and test)."""
    from personalize import synthetic

    return synthetic.write_corpus(corpus, tmp_path_factory.mktemp("rescore") / "data")


@pytest.fixture(scope="module")
def learned_dir(corpus, tmp_path_factory) -> Path:
    """An agent (barely trained: the scores only need to exist) knowing lec_cosmic and oliver,
    saved to a directory (read-only use: copy it)."""
    from personalize import Agent

    agent = Agent.pretrain(corpus.source.train, iterations=2, seed=0, device="cpu")
    target = corpus.targets[0]
    agent.learn_speaker(target.name, target.train.subset(minutes=2), "finetune", iterations=2)
    path = tmp_path_factory.mktemp("rescore-agent") / "agent"
    agent.save(path)
    return path


@pytest.fixture
def agent_dir(learned_dir, tmp_path) -> Path:
    """A private copy of the learned agent."""
    return Path(shutil.copytree(learned_dir, tmp_path / "agent"))


def manifest(agent_dir: Path) -> bytes:
    return (agent_dir / "manifest.json").read_bytes()


# ------------------------------------------------------------------------------- the record


def test_a_record_written_before_scored_at_loads_and_was_scored_at_learning():
    old = {"name": "oliver", "row": 1, "strategy": "finetune", "learned_at": "2026-01-02T03:04:05"}
    record = SpeakerRecord.model_validate_json(json.dumps(old))
    assert record.scored_at is None
    assert record.scored == "2026-01-02T03:04:05"
    rescored = record.model_copy(update={"scored_at": "2026-02-03T04:05:06"})
    assert rescored.scored == "2026-02-03T04:05:06"
    again = SpeakerRecord.model_validate_json(rescored.model_dump_json())
    assert again == rescored


# --------------------------------------------------------------------------- Agent.rescore


def test_rescore_stores_the_held_out_scores_as_a_new_version(agent_dir, corpus):
    from personalize import Agent

    agent = Agent.load(agent_dir)
    target = corpus.targets[0]
    before = {s.name: s.model_copy(deep=True) for s in agent.speakers}
    version = agent.version
    features = target.test.clips[0].audio[:400]
    poses = agent.generate(features=features, speaker=target.name)

    scores = agent.rescore({target.name: target.test})

    assert scores[target.name] == pytest.approx(agent.evaluate(target.test, speaker=target.name))
    assert agent.history[-1]["action"] == "rescore oliver"
    reloaded = Agent.load(agent_dir)  # committed to disk, through the agent's commit
    assert reloaded.version == version + 1 == agent.version
    record = reloaded.registry.get(target.name)
    assert record.metrics == pytest.approx(scores[target.name])
    assert record.scored_at is not None and record.scored_at >= record.learned_at
    assert record.model_dump(exclude={"metrics", "scored_at"}) == before[target.name].model_dump(
        exclude={"metrics", "scored_at"}
    )
    assert reloaded.registry.get("lec_cosmic") == before["lec_cosmic"]  # not re-scored
    np.testing.assert_array_equal(
        reloaded.generate(features=features, speaker=target.name), poses
    )  # the weights did not change


def test_a_rescore_that_fails_leaves_the_agent_as_it_was(agent_dir, corpus):
    from personalize import Agent
    from personalize.data.experience import Experience
    from personalize.errors import ConfigError, DataError, UnknownSpeakerError

    agent = Agent.load(agent_dir)
    on_disk, version = manifest(agent_dir), agent.version
    target = corpus.targets[0]
    too_short = Experience(target.name, [target.test.clips[0].crop(0, 10)])
    with pytest.raises(DataError):
        agent.rescore({"lec_cosmic": corpus.source.test, target.name: too_short})
    with pytest.raises(UnknownSpeakerError, match="maher"):
        agent.rescore({"maher": target.test})
    with pytest.raises(ConfigError):
        agent.rescore({})
    assert agent.version == version and manifest(agent_dir) == on_disk
    assert agent.registry.get("lec_cosmic").scored_at is None


# ------------------------------------------------------------------------------------- CLI


def test_speakers_says_when_each_score_was_measured(agent_dir):
    result = invoke("speakers", agent_dir)
    assert result.exit_code == 0, result.output
    assert "scored" in result.stdout and "at learning" in result.stdout
    assert "higher is better" in result.stdout


def test_speakers_rescore_scores_what_has_data_and_says_why_not_the_rest(
    agent_dir, data_dir, tmp_path
):
    from personalize import Agent

    partial = Path(shutil.copytree(data_dir, tmp_path / "data"))
    shutil.rmtree(partial / "lec_cosmic" / "test")  # the source has no held-out data here
    result = invoke("speakers", agent_dir, "--rescore", "--data", partial, "--json")
    assert result.exit_code == 0, result.output
    described = json.loads(result.stdout)
    assert described["rescored"] == ["oliver"]
    assert list(described["not_rescored"]) == ["lec_cosmic"]
    oliver = next(s for s in described["speakers"] if s["name"] == "oliver")
    assert oliver["scored_at"] is not None
    agent = Agent.load(agent_dir)
    test = agent.registry.get("oliver")
    assert test.metrics["pck"] == pytest.approx(
        agent.evaluate(_test_of(partial, "oliver"), speaker="oliver")["pck"]
    )

    shown = invoke("speakers", agent_dir, "--rescore", "--data", partial)
    assert shown.exit_code == 0, shown.output
    assert "re-scored oliver" in shown.stdout
    assert "not re-scored: lec_cosmic:" in shown.stdout
    assert "at learning" in shown.stdout  # lec_cosmic's scores are still those of pretraining


def _test_of(data: Path, speaker: str):
    from personalize.data.layout import load_speaker_data

    return load_speaker_data(data, speaker, "test")


def test_speakers_rescore_of_one_speaker_from_a_folder_of_clips(agent_dir, data_dir):
    result = invoke(
        "speakers", agent_dir, "--rescore", "--speaker", "oliver", "--data",
        data_dir / "oliver" / "test", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["rescored"] == ["oliver"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--rescore"], "--data"),
        (["--data", "DATA"], "--rescore"),
        (["--rescore", "--speaker", "maher", "--data", "DATA"], "maher"),
    ],
)
def test_speakers_rescore_refuses_bad_options_and_leaves_the_agent(
    agent_dir, data_dir, args, needle
):
    on_disk = manifest(agent_dir)
    result = invoke("speakers", agent_dir, *(data_dir if a == "DATA" else a for a in args))
    assert result.exit_code == 1
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], lines
    assert manifest(agent_dir) == on_disk


def test_speakers_rescore_with_no_data_of_any_speaker_names_each_reason(agent_dir, tmp_path):
    empty = tmp_path / "empty"
    (empty / "maher" / "test").mkdir(parents=True)
    on_disk = manifest(agent_dir)
    result = invoke("speakers", agent_dir, "--rescore", "--data", empty)
    assert result.exit_code == 1
    assert "nothing to re-score" in result.stderr
    assert "lec_cosmic" in result.stderr and "oliver" in result.stderr
    assert manifest(agent_dir) == on_disk
