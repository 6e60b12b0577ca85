"""Tests of the Agent's Python API end to end on the tiny agent (SPEC 4, 9)."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch
from personalize.strategies.base import LearningContext, StrategyOutcome
from personalize.strategies.finetune import Finetune
from personalize.strategies.registry import register

from personalize import Agent
from personalize.data.audio import SAMPLE_RATE, audio_features
from personalize.data.experience import Clip, Experience
from personalize.errors import (
    AgentStorageError,
    AudioError,
    ConfigError,
    DataError,
    PersonalizeError,
    UnknownSpeakerError,
)
from personalize.training import LoopPlugin

QUICK = dict(strategy="finetune", iterations=4, batch_size=8)
SCORE_KEYS = {
    "pck", "l1", "fid", "w1_speed", "w1_accel",  # SPEC 6
    "bc", "diversity", "grounding_pck", "grounding_bc",  # issue 11
}  # fmt: skip


# -- test strategies ----------------------------------------------------------------------


@register
class _KeepsInputs(Finetune):
    """Finetune that keeps the new speaker's inputs (to test forgetting a speaker's memory)."""

    name = "test-keeps-inputs"
    keeps = "inputs"


class _Boom(RuntimeError):
    pass


class _ExplodeAt(LoopPlugin):
    def __init__(self, iteration: int):
        self.iteration = iteration

    def after_iteration(self, loop):
        if loop.iteration == self.iteration:
            raise _Boom(f"strategy failed at iteration {loop.iteration}")


@register
class _Explodes(Finetune):
    """Trains a few steps in place on the agent's working copy, then raises."""

    name = "test-explodes"

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        bank = ctx.new_bank()
        self.run_loop(ctx, lambda loop: bank.sample(8, loop.sampler), plugins=[_ExplodeAt(3)])
        raise AssertionError("unreachable")


# -- fixtures -----------------------------------------------------------------------------


def _exp(corpus, target: int = 0, minutes: float = 1.0) -> Experience:
    return corpus.targets[target].train.subset(minutes=minutes, seed=0)


@pytest.fixture(scope="module")
def taught(tiny_agent_session, tiny_corpus):
    """The tiny agent after learning two speakers (read-only: copy before changing)."""
    agent = copy.deepcopy(tiny_agent_session)
    agent.learn_speaker("maher", _exp(tiny_corpus, 0), **QUICK)
    keeps = {**QUICK, "strategy": "test-keeps-inputs"}
    agent.learn_speaker("oliver", _exp(tiny_corpus, 1), **keeps)
    return agent


@pytest.fixture(scope="module")
def speech(tiny_corpus) -> np.ndarray:
    """6 s of the synthetic corpus's speech waveform at 16 kHz."""
    wave = tiny_corpus.targets[0].synthesize("test", 0, features=False).wave
    return wave[: 6 * SAMPLE_RATE].copy()


@pytest.fixture(scope="module")
def speech_file(speech, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("audio") / "talk.wav"
    sf.write(path, speech, SAMPLE_RATE, subtype="FLOAT")
    return path


def _weights(agent: Agent) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in agent.model.state_dict().items()}


def _same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _copy_dir(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "agent"
    shutil.copytree(src, dst)
    return dst


# -- learning -------------------------------------------------------------------------------


def test_learn_speaker_reports(tiny_agent, tiny_corpus):
    source = tiny_agent.speakers[0].name
    report = tiny_agent.learn_speaker("maher", _exp(tiny_corpus), **QUICK)
    assert report.speaker == "maher" and report.strategy == "finetune"
    assert report.iterations == 4 and report.seconds > 0
    assert set(report.metrics) == SCORE_KEYS and all(np.isfinite(list(report.metrics.values())))
    assert list(report.baselines) == ["median", "retrieval", "source", "truth"]
    for which in ("median", "retrieval", "source"):  # the same held-out slice, the same keys
        assert set(report.baselines[which]) == SCORE_KEYS
    assert report.baselines["median"]["grounding_pck"] == 0.0  # a still pose ignores speech
    assert report.version == tiny_agent.version == 2
    assert report.config["iterations"] == 4 and report.memory_bytes == 0
    assert len(report.history) > 0 and report.losses
    json.dumps(report.to_dict())  # JSON-friendly
    assert [s.name for s in tiny_agent.speakers] == [source, "maher"]
    record = tiny_agent.speakers[1]
    assert record.strategy == "finetune" and record.row == 1 and record.memory_kind == "nothing"
    assert record.data_seconds == pytest.approx(14 * 64 / 15)  # 14 windows of 64 frames
    assert record.metrics == report.metrics


def test_speakers_are_in_learning_order(taught):
    names = [s.name for s in taught.speakers]
    assert names[1:] == ["maher", "oliver"]
    assert [s.row for s in taught.speakers] == [0, 1, 2]
    assert taught.speakers[2].memory_kind == "inputs" and taught.speakers[2].memory_bytes > 0
    assert set(taught.memory) == {"oliver"}
    assert [v["action"] for v in taught.history] == ["pretrain", "learn maher", "learn oliver"]


# -- generation -----------------------------------------------------------------------------


def test_generate_from_file_array_and_features(taught, speech, speech_file):
    from_file = taught.generate(speech_file, speaker="maher")
    assert from_file.shape == (6 * 15, 52, 2) and from_file.dtype == np.float32
    assert np.all(np.isfinite(from_file)) and np.all(from_file[:, 0] == 0)  # neck at origin
    from_array = taught.generate(speech, speaker="maher", sample_rate=SAMPLE_RATE)
    np.testing.assert_array_equal(from_array, from_file)
    feats = audio_features(speech, SAMPLE_RATE)
    np.testing.assert_array_equal(taught.generate(features=feats, speaker="maher"), from_file)
    z = taught.generate(features=feats, speaker="maher", normalized=True)
    assert z.shape == (90, 96)
    np.testing.assert_allclose(taught.stats.decode(z), from_file, atol=1e-3)
    # Resampled input of the same speech gives nearly the same gestures.
    import librosa

    wave_44k = librosa.resample(speech, orig_sr=SAMPLE_RATE, target_sr=44_100)
    resampled = taught.generate(wave_44k, speaker="maher", sample_rate=44_100)
    assert abs(len(resampled) - len(from_file)) <= 1


@pytest.mark.parametrize("seconds", [1.0, 4.0, 4.3, 10.0])
def test_generated_length_follows_the_audio(taught, speech, seconds):
    wave = np.tile(speech, 2)[: int(seconds * SAMPLE_RATE)]
    poses = taught.generate(wave, speaker="oliver", sample_rate=SAMPLE_RATE)
    assert abs(len(poses) - seconds * 15) <= 1


def test_speakers_generate_differently(taught, speech):
    a = taught.generate(speech, speaker="maher", sample_rate=SAMPLE_RATE)
    b = taught.generate(speech, speaker=taught.speakers[0].name, sample_rate=SAMPLE_RATE)
    assert not np.array_equal(a, b)


def test_evaluate_keys(taught, tiny_corpus):
    scores = taught.evaluate(tiny_corpus.targets[0].test, speaker="maher")
    assert set(scores) == SCORE_KEYS and 0 <= scores["pck"] <= 1
    source = taught.evaluate(tiny_corpus.source.test)  # speaker taken from the experience
    assert set(source) == SCORE_KEYS


def test_evaluate_beside_the_baselines(taught, tiny_corpus):
    from personalize.baselines import median_baseline
    from personalize.evaluation import evaluate_model, evaluation_windows, score_windows

    target = tiny_corpus.targets[0]
    train = target.train.subset(minutes=1, seed=0)
    table = taught.evaluate(target.test, speaker="maher", baselines=train)
    assert list(table) == ["model", "median", "retrieval", "source", "truth"]
    assert table["model"] == taught.evaluate(target.test, speaker="maher")
    windows = evaluation_windows(target.test)
    median = score_windows(median_baseline(train, target.test), windows, taught.stats)
    assert table["median"] == median
    # source: the agent as pretrained, with the source speaker's row (maher is not a source)
    model, row = taught.source_model("maher")
    assert row == 0 and table["source"] == evaluate_model(model, taught.stats, target.test, 0)


def test_source_model_is_the_pretrained_version(tiny_agent_session, taught, tiny_corpus):
    model, row = taught.source_model(taught.speakers[0].name)
    pretrained = tiny_agent_session.model.state_dict()
    assert row == 0 and model.state_dict().keys() == pretrained.keys()
    assert all(torch.equal(v, pretrained[k]) for k, v in model.state_dict().items())
    assert not all(  # learning maher changed the shared weights, not the source model
        torch.equal(v, pretrained[k])
        for k, v in taught.model.state_dict().items()
        if k in pretrained and v.shape == pretrained[k].shape
    )


# -- persistence and versions --------------------------------------------------------------


def test_save_load_gives_identical_generation(taught, speech, tmp_path):
    agent = copy.deepcopy(taught)
    agent.save(tmp_path / "a")
    loaded = Agent.load(tmp_path / "a", device="cpu")
    assert [s.name for s in loaded.speakers] == [s.name for s in taught.speakers]
    assert loaded.version == taught.version and loaded.history == taught.history
    assert _same_weights(_weights(loaded), _weights(taught))
    assert not loaded.model.training
    for name in ("maher", "oliver", taught.speakers[0].name):
        np.testing.assert_array_equal(
            loaded.generate(speech, speaker=name, sample_rate=SAMPLE_RATE),
            taught.generate(speech, speaker=name, sample_rate=SAMPLE_RATE),
        )
    np.testing.assert_array_equal(
        loaded.memory["oliver"].tensors["audio"], taught.memory["oliver"].tensors["audio"]
    )
    old = Agent.load(tmp_path / "a", version=2, device="cpu")
    assert [s.name for s in old.speakers][1:] == ["maher"]
    files = {p.suffix for p in (tmp_path / "a" / "blobs").iterdir()}
    assert files == {".safetensors"}


def test_rollback_restores_the_pretrained_agent(tiny_agent_session, taught, speech, tmp_path):
    agent = copy.deepcopy(taught)
    agent.save(tmp_path / "a")
    source = tiny_agent_session.speakers[0].name
    agent.rollback(1)
    assert [s.name for s in agent.speakers] == [source]
    assert agent.version == 4 and agent.history[-1]["action"] == "rollback to 1"
    assert agent.memory == {}
    assert _same_weights(_weights(agent), _weights(tiny_agent_session))
    np.testing.assert_array_equal(
        agent.generate(speech, speaker=source, sample_rate=SAMPLE_RATE),
        tiny_agent_session.generate(speech, speaker=source, sample_rate=SAMPLE_RATE),
    )
    with pytest.raises(UnknownSpeakerError):
        agent.generate(speech, speaker="maher", sample_rate=SAMPLE_RATE)
    on_disk = Agent.load(tmp_path / "a", device="cpu")
    assert on_disk.version == 4 and [s.name for s in on_disk.speakers] == [source]
    with pytest.raises(AgentStorageError, match="version 9 does not exist"):
        agent.rollback(9)


def test_forget_speaker(taught, speech):
    agent = copy.deepcopy(taught)
    kept = {n: agent.generate(speech, speaker=n, sample_rate=SAMPLE_RATE)
            for n in ("maher", agent.speakers[0].name)}  # fmt: skip
    version = agent.version
    agent.forget_speaker("oliver")
    assert "oliver" not in [s.name for s in agent.speakers]
    assert "oliver" not in agent.memory and agent.version == version + 1
    assert agent.history[-1]["action"] == "forget oliver"
    with pytest.raises(UnknownSpeakerError, match="oliver"):
        agent.generate(speech, speaker="oliver", sample_rate=SAMPLE_RATE)
    for name, poses in kept.items():
        np.testing.assert_array_equal(
            agent.generate(speech, speaker=name, sample_rate=SAMPLE_RATE), poses
        )
    # The style row holds no trace of the speaker: the mean of the remaining rows.
    table = agent.model.generator.style.weight.detach()
    torch.testing.assert_close(table[2], table[:2].mean(0))
    with pytest.raises(UnknownSpeakerError):
        agent.forget_speaker("oliver")


# -- registry validation ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "match"),
    [("", "non-empty"), ("   ", "non-empty"), ("a/b", "path separator"),
     ("a\\b", "path separator"), ("..", "path separator"), ("-x", "invalid")],
)  # fmt: skip
def test_bad_speaker_names(tiny_agent, tiny_corpus, name, match):
    with pytest.raises(ConfigError, match=match):
        tiny_agent.learn_speaker(name, _exp(tiny_corpus), **QUICK)
    assert tiny_agent.version == 1


def test_duplicate_needs_replace(taught, tiny_corpus):
    agent = copy.deepcopy(taught)
    with pytest.raises(ConfigError, match="already exists; pass replace=True"):
        agent.learn_speaker("maher", _exp(tiny_corpus, 2), **QUICK)
    version = agent.version
    report = agent.learn_speaker("maher", _exp(tiny_corpus, 2), replace=True, **QUICK)
    assert report.version == version + 1
    names = [s.name for s in agent.speakers]
    assert names.count("maher") == 1 and len(names) == 3


def test_unknown_strategy_and_settings(tiny_agent, tiny_corpus):
    with pytest.raises(PersonalizeError, match="unknown strategy 'nope'"):
        tiny_agent.learn_speaker("maher", _exp(tiny_corpus), strategy="nope")
    with pytest.raises(ConfigError, match="valid settings"):
        tiny_agent.learn_speaker("maher", _exp(tiny_corpus), strategy="finetune", iters=3)
    with pytest.raises(DataError, match="must be an Experience"):
        tiny_agent.learn_speaker("maher", "data/maher", strategy="finetune")
    assert tiny_agent.version == 1 and len(tiny_agent.speakers) == 1


# -- transactions ---------------------------------------------------------------------------


def test_failure_mid_training_changes_nothing(tiny_agent_dir, tiny_corpus, tmp_path):
    path = _copy_dir(tiny_agent_dir, tmp_path)
    agent = Agent.load(path, device="cpu")
    before = _weights(agent)
    names, version = [s.name for s in agent.speakers], agent.version
    manifest = (path / "manifest.json").read_bytes()
    blobs = sorted(p.name for p in (path / "blobs").iterdir())
    with pytest.raises(_Boom, match="iteration 3"):
        agent.learn_speaker("maher", _exp(tiny_corpus), strategy="test-explodes", iterations=8)
    # In memory.
    assert agent.version == version and [s.name for s in agent.speakers] == names
    assert _same_weights(_weights(agent), before)
    assert agent.model.num_speakers == len(names) and not agent.model.training
    # On disk.
    assert (path / "manifest.json").read_bytes() == manifest
    assert sorted(p.name for p in (path / "blobs").iterdir()) == blobs
    again = Agent.load(path, device="cpu")
    assert again.version == version and _same_weights(_weights(again), before)
    # And the agent still learns afterwards.
    agent.learn_speaker("maher", _exp(tiny_corpus), **QUICK)
    assert Agent.load(path, device="cpu").version == version + 1


def test_interrupt_mid_training_changes_nothing(tiny_agent, tiny_corpus, monkeypatch):
    before, version = _weights(tiny_agent), tiny_agent.version

    def interrupt(self, loop):
        if loop.iteration == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(_ExplodeAt, "after_iteration", interrupt)
    with pytest.raises(KeyboardInterrupt):
        tiny_agent.learn_speaker("maher", _exp(tiny_corpus), strategy="test-explodes")
    assert tiny_agent.version == version and _same_weights(_weights(tiny_agent), before)
    assert len(tiny_agent.speakers) == 1


# -- corrupt agent directories ------------------------------------------------------------


def _manifest(path: Path) -> dict:
    """The agent's history as one dict (``versions``, ``checksums``), whatever its format."""
    from personalize.storage import read_manifest

    return read_manifest(path).model_dump(mode="json")


def test_garbage_manifest(tiny_agent_dir, tmp_path):
    path = _copy_dir(tiny_agent_dir, tmp_path)
    (path / "manifest.json").write_bytes(b"{not json at all")
    with pytest.raises(AgentStorageError, match="manifest.json is corrupt"):
        Agent.load(path)
    (path / "manifest.json").write_text(json.dumps({"format_version": 1, "versions": "x"}))
    with pytest.raises(AgentStorageError, match="manifest.json is invalid"):
        Agent.load(path)


def test_missing_manifest_or_directory(tiny_agent_dir, tmp_path):
    with pytest.raises(AgentStorageError, match="does not exist"):
        Agent.load(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(AgentStorageError, match="manifest.json is missing"):
        Agent.load(tmp_path / "empty")


def test_missing_blob(tiny_agent_dir, tmp_path):
    path = _copy_dir(tiny_agent_dir, tmp_path)
    weights = _manifest(path)["versions"][-1]["weights"]
    (path / "blobs" / weights).unlink()
    with pytest.raises(AgentStorageError, match=f"blobs/{weights} is missing"):
        Agent.load(path)


def test_flipped_bytes_fail_the_checksum(tiny_agent_dir, tmp_path):
    path = _copy_dir(tiny_agent_dir, tmp_path)
    weights = _manifest(path)["versions"][-1]["weights"]
    blob = path / "blobs" / weights
    data = bytearray(blob.read_bytes())
    data[len(data) // 2] ^= 0xFF
    blob.write_bytes(bytes(data))
    with pytest.raises(AgentStorageError, match=f"blobs/{weights} does not match its checksum"):
        Agent.load(path)


def test_unsupported_format_version(tiny_agent_dir, tmp_path):
    path = _copy_dir(tiny_agent_dir, tmp_path)
    head = json.loads((path / "manifest.json").read_text())
    head["format_version"] = 99
    (path / "manifest.json").write_text(json.dumps(head))
    with pytest.raises(AgentStorageError, match="format version 99; this library reads versions"):
        Agent.load(path)


def test_unknown_version_on_load(tiny_agent_dir):
    with pytest.raises(AgentStorageError, match="version 5 does not exist"):
        Agent.load(tiny_agent_dir, version=5)


# -- bad inputs to generate -------------------------------------------------------------------


def _bad_generate_calls(speech):
    return [
        (dict(audio=speech, speaker="nobody", sample_rate=SAMPLE_RATE), UnknownSpeakerError,
         "'nobody' is unknown; known speakers: .*maher, oliver"),
        (dict(audio=np.zeros(SAMPLE_RATE, np.float32), sample_rate=SAMPLE_RATE), AudioError,
         "silent"),
        (dict(audio=np.zeros(0, np.float32), sample_rate=SAMPLE_RATE), AudioError, "empty"),
        (dict(audio=speech[:300], sample_rate=SAMPLE_RATE), AudioError, "too short"),
        (dict(audio=speech), AudioError, "sample_rate"),
        (dict(audio="/no/such/file.wav"), AudioError, "does not exist"),
        (dict(features=np.full((500, 64), np.nan, np.float32)), AudioError, "NaN"),
        (dict(features=np.zeros((500, 32), np.float32)), AudioError, r"expected \(T_a, 64\)"),
        (dict(features=np.zeros(500, np.float32)), AudioError, "shape"),
        (dict(), ConfigError, "exactly one of audio or features"),
        (dict(audio=speech, features=np.zeros((500, 64), np.float32),
              sample_rate=SAMPLE_RATE), ConfigError, "exactly one"),
    ]  # fmt: skip


def test_bad_generate_inputs_are_clear_errors_and_change_nothing(taught, speech):
    agent = copy.deepcopy(taught)
    before, version = _weights(agent), agent.version
    for kwargs, error, match in _bad_generate_calls(speech):
        kwargs = {"speaker": "maher", **kwargs}
        with pytest.raises(error, match=match):
            agent.generate(**kwargs)
        assert issubclass(error, PersonalizeError)
    with pytest.raises(ConfigError, match="needs speaker="):
        agent.generate(speech, sample_rate=SAMPLE_RATE)
    assert agent.version == version and _same_weights(_weights(agent), before)
    assert [s.name for s in agent.speakers] == [s.name for s in taught.speakers]


def test_text_feature_mismatch_is_a_data_error(tiny_agent, tiny_corpus):
    exp = _exp(tiny_corpus)
    with_text = Experience(
        exp.speaker,
        tuple(Clip(c.audio, c.poses, np.zeros((c.num_frames, 8), np.float32), c.name)
              for c in exp.clips),
    )  # fmt: skip
    with pytest.raises(DataError, match="expects text features of size 0"):
        tiny_agent.learn_speaker("maher", with_text, **QUICK)
    assert tiny_agent.version == 1


def test_too_little_data_is_a_data_error(tiny_agent, tiny_corpus):
    one_window = tiny_corpus.targets[0].train.subset(minutes=64 / 900, seed=0)
    assert one_window.num_frames == 64
    with pytest.raises(DataError, match="too short to split"):
        tiny_agent.learn_speaker("maher", one_window, **QUICK)
    assert tiny_agent.version == 1


# -- one transaction for every change (issue 14; issue 15 items 2 and 5) ------------------


def _snapshot(agent: Agent) -> dict:
    """Everything of an agent in memory that a refused change must leave as it was."""
    return {
        "version": agent.version,
        "history": agent.history,
        "registry": agent.registry.model_dump(),
        "memory": {k: {n: a.copy() for n, a in m.tensors.items()} for k, m in agent.memory.items()},
        "adapters": dict(agent.adapters),
        "weights": _weights(agent),
        "num_speakers": agent.model.num_speakers,
        "stats": {k: np.array(v, copy=True) for k, v in agent.stats.to_tensors().items()},
    }


def _assert_unchanged(agent: Agent, before: dict) -> None:
    after = _snapshot(agent)
    for key in ("version", "history", "registry", "adapters", "num_speakers"):
        assert after[key] == before[key], key
    assert _same_weights(after["weights"], before["weights"])
    assert after["memory"].keys() == before["memory"].keys()
    for name, arrays in before["memory"].items():
        for k, v in arrays.items():
            np.testing.assert_array_equal(after["memory"][name][k], v)
    for k, v in before["stats"].items():
        np.testing.assert_array_equal(after["stats"][k], v)


@pytest.fixture
def two_copies(taught, tmp_path):
    """The taught agent saved to a directory, and two Agent objects loaded from it."""
    copy.deepcopy(taught).save(tmp_path / "a")
    return tmp_path / "a", Agent.load(tmp_path / "a", device="cpu"), Agent.load(tmp_path / "a")


def test_pretrain_result_is_none_after_load(tiny_agent_session, tiny_agent_dir):
    assert tiny_agent_session.pretrain_result is not None
    assert tiny_agent_session.pretrain_result.iterations > 0
    assert Agent.load(tiny_agent_dir).pretrain_result is None


def test_a_refused_forget_leaves_the_agent_unchanged(two_copies):
    path, mine, other = two_copies
    before = _snapshot(mine)
    with pytest.raises(UnknownSpeakerError, match="nobody"):
        mine.forget_speaker("nobody")
    _assert_unchanged(mine, before)
    other.forget_speaker("maher")  # another writer commits first
    with pytest.raises(AgentStorageError, match="changed on disk"):
        mine.forget_speaker("oliver")
    _assert_unchanged(mine, before)
    assert "oliver" in mine.memory and "oliver" in Agent.load(path).registry


def test_a_refused_rollback_leaves_the_agent_unchanged(two_copies):
    path, mine, other = two_copies
    before = _snapshot(mine)
    other.forget_speaker("maher")
    with pytest.raises(AgentStorageError, match="changed on disk"):
        mine.rollback(1)
    _assert_unchanged(mine, before)
    # A version that cannot be read back (a blob deleted under it): refused, still unchanged.
    again = Agent.load(path, device="cpu")
    before = _snapshot(again)
    (path / "blobs" / _manifest(path)["versions"][0]["stats"]).unlink()
    with pytest.raises(AgentStorageError, match="is missing"):
        again.rollback(1)
    _assert_unchanged(again, before)


def test_a_stale_save_onto_its_own_directory_is_refused(two_copies):
    path, mine, other = two_copies
    mine.save(path)  # nothing changed on disk: saving onto its own directory is fine
    other.forget_speaker("maher")
    manifest = (path / "manifest.json").read_bytes()
    with pytest.raises(AgentStorageError, match="changed on disk"):
        mine.save(path)  # would drop the other's commit
    assert (path / "manifest.json").read_bytes() == manifest
    assert Agent.load(path).history[-1]["action"] == "forget maher"
    Agent.load(path).save(path)  # a fresh copy saves


def test_learn_restores_the_agent_when_the_commit_is_refused(two_copies, tiny_corpus):
    path, mine, other = two_copies
    before = _snapshot(mine)
    other.forget_speaker("maher")
    with pytest.raises(AgentStorageError, match="changed on disk"):
        mine.learn_speaker("chemistry", _exp(tiny_corpus, 2), **QUICK)
    _assert_unchanged(mine, before)
