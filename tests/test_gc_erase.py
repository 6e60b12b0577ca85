"""``gc`` removes what killed commits leave and nothing a version needs; ``forget --erase``
rewrites the history so that no file keeps the speaker; the manifest is per-version records
(issue 15.6, 15.8)."""

from __future__ import annotations

import copy
import json
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load as load_safetensors
from typer.testing import CliRunner

from personalize import Agent
from personalize.cli import app
from personalize.data.experience import Clip, Experience
from personalize.errors import AgentStorageError, ConfigError, UnknownSpeakerError
from personalize.storage import (
    BLOBS,
    MANIFEST,
    VERSIONS,
    agent_lock,
    collect_garbage,
    read_manifest,
)

QUICK = dict(iterations=3, batch_size=8, holdout=0)
MAGIC = np.float32(7.123457)
"""A value the secret speaker's audio features carry in mel bin 0 (nothing else has it)."""
SECRET = "zed-secret-42"
runner = CliRunner()


def _marked(exp: Experience) -> Experience:
    clips = []
    for clip in exp.clips:
        audio = np.array(clip.audio, dtype=np.float32)
        audio[:, 0] = MAGIC
        clips.append(Clip(audio, clip.poses, clip.text, clip.name))
    return Experience(exp.speaker, clips, source="secret recordings")


def _blob_tensors(root: Path) -> dict[str, dict[str, torch.Tensor]]:
    return {p.name: load_safetensors(p.read_bytes()) for p in (root / BLOBS).iterdir()}


def _holds_magic(tensors: dict[str, torch.Tensor]) -> bool:
    return any(
        t.dtype == torch.float32 and bool((t == torch.tensor(MAGIC)).any())
        for t in tensors.values()
    )


def _holds_row(tensors: dict[str, torch.Tensor], row: torch.Tensor) -> bool:
    """Whether any 2-D tensor of the right width has ``row`` as one of its rows."""
    return any(
        t.ndim == 2 and t.shape[1] == row.numel() and bool((t == row).all(1).any())
        for t in tensors.values()
    )


def _outputs(agent: Agent, features: np.ndarray) -> dict[str, np.ndarray]:
    return {n: agent.generate(features=features, speaker=n) for n in agent.registry.names()}


@pytest.fixture
def agent_dir(tiny_agent_dir, tmp_path) -> Path:
    return Path(shutil.copytree(tiny_agent_dir, tmp_path / "agent"))


@pytest.fixture
def secret_agent(agent_dir, tiny_corpus):
    """The tiny agent with the secret speaker (real data kept: ``replay``), then oliver."""
    agent = Agent.load(agent_dir, device="cpu")
    secret = _marked(tiny_corpus.targets[0].train.subset(minutes=1, seed=0))
    agent.learn_speaker(SECRET, secret, "replay", license="consent 2024-01", **QUICK)
    agent.learn_speaker("oliver", tiny_corpus.targets[1].train.subset(1, seed=0), "replay", **QUICK)
    return agent


# -- gc -------------------------------------------------------------------------------------


def _leftovers(root: Path) -> dict[str, int]:
    """What killed commits leave: temporary files, an orphan blob, a partial folder."""
    files = {
        ".manifest.json.k3j2.tmp": 120,
        f"{BLOBS}/.{'a' * 64}.safetensors.x81.tmp": 3000,
        f"{BLOBS}/{'b' * 64}.safetensors": 5000,  # written, then killed before the head
        f"{VERSIONS}/.9-{'c' * 64}.json.q1.tmp": 40,
        f"{VERSIONS}/9-{'d' * 64}.json": 70,  # a version file no head lists
    }
    for rel, size in files.items():
        (root / rel).parent.mkdir(exist_ok=True)
        (root / rel).write_bytes(b"x" * size)
    partial = root / ".export.z9.partial"
    partial.mkdir()
    (partial / "half.bin").write_bytes(b"y" * 10)
    return {**files, partial.name: 10}


def test_gc_removes_what_killed_commits_leave_and_every_version_still_loads(agent_dir):
    agent = Agent.load(agent_dir, device="cpu")
    agent.rollback(1)  # two versions
    needed = {p.name for p in (agent_dir / BLOBS).iterdir()}
    leftovers = _leftovers(agent_dir)
    (agent_dir / "notes.txt").write_text("the operator's own file")

    report = Agent.load(agent_dir).gc()
    assert sorted(report["paths"]) == sorted(leftovers)
    assert report["removed"] == len(leftovers) and report["bytes"] == sum(leftovers.values())
    assert {p.name for p in (agent_dir / BLOBS).iterdir()} == needed
    assert (agent_dir / "notes.txt").exists() and (agent_dir / ".lock").exists()
    for record in Agent.load(agent_dir).history:
        Agent.load(agent_dir, version=record["version"])
    assert collect_garbage(agent_dir).count == 0  # nothing left to remove


def test_gc_after_a_commit_killed_before_its_head(agent_dir, tiny_corpus, monkeypatch):
    """A commit that dies after writing its blobs (the head never replaced) leaves orphans."""
    import personalize.versioning as versioning

    agent = Agent.load(agent_dir, device="cpu")
    head = (agent_dir / MANIFEST).read_bytes()
    blobs = {p.name for p in (agent_dir / BLOBS).iterdir()}

    def killed(root, manifest):
        raise KeyboardInterrupt  # as a SIGKILL would: after the blobs, before the head

    monkeypatch.setattr(versioning, "write_manifest", killed)
    with pytest.raises(KeyboardInterrupt):
        agent.learn_speaker("oliver", tiny_corpus.targets[1].train.subset(1), "finetune", **QUICK)
    monkeypatch.undo()
    assert (agent_dir / MANIFEST).read_bytes() == head
    orphans = {p.name for p in (agent_dir / BLOBS).iterdir()} - blobs
    assert orphans
    report = collect_garbage(agent_dir)
    assert {Path(p).name for p in report.removed} == orphans
    assert {p.name for p in (agent_dir / BLOBS).iterdir()} == blobs
    again = Agent.load(agent_dir)
    again.learn_speaker("oliver", tiny_corpus.targets[1].train.subset(1), "finetune", **QUICK)


def test_gc_refuses_a_corrupt_agent_and_waits_for_the_lock(agent_dir):
    _leftovers(agent_dir)
    before = sorted(p.name for p in (agent_dir / BLOBS).iterdir())
    head = agent_dir / MANIFEST
    good = head.read_bytes()
    head.write_text("{ not json")
    with pytest.raises(AgentStorageError, match="corrupt"):
        collect_garbage(agent_dir)
    assert sorted(p.name for p in (agent_dir / BLOBS).iterdir()) == before
    head.write_bytes(good)

    errors: list[Exception] = []
    with agent_lock(agent_dir):

        def other() -> None:
            try:
                collect_garbage(agent_dir, timeout=0.2)
            except AgentStorageError as error:
                errors.append(error)

        thread = threading.Thread(target=other)
        thread.start()
        thread.join()
    assert errors and "locked by another process" in str(errors[0])


def test_gc_command(agent_dir):
    _leftovers(agent_dir)
    result = runner.invoke(app, ["gc", str(agent_dir), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["removed"] == 6
    result = runner.invoke(app, ["gc", str(agent_dir)])
    assert result.exit_code == 0 and "removed 0 file(s)" in result.stdout


def test_gc_in_memory_drops_unreferenced_blobs(tiny_agent):
    tiny_agent._store._pending["orphan.safetensors"] = b"12345"
    assert tiny_agent.gc() == {"removed": 1, "bytes": 5, "paths": ["blobs/orphan.safetensors"]}


# -- erase ------------------------------------------------------------------------------------


def test_erase_leaves_no_trace_of_the_speaker_in_any_file(secret_agent, tiny_corpus):
    agent, root = secret_agent, secret_agent.path
    row = agent.registry.get(SECRET).row
    style = agent.model.generator.style.weight[row].detach().clone()
    classify = agent.model.style_encoder.classify.weight[row].detach().clone()
    features = tiny_corpus.targets[2].test.clips[0].audio[:1500]
    # The positive control: before erasing, the files do hold the speaker.
    tensors = _blob_tensors(root)
    assert any(_holds_magic(t) for t in tensors.values())
    assert any(_holds_row(t, style) for t in tensors.values())
    agent.forget_speaker(SECRET)  # a plain forget keeps it in earlier versions
    assert any(_holds_magic(t) for t in _blob_tensors(root).values())
    others = _outputs(agent, features)

    Agent.load(root).forget_speaker(SECRET, erase=True)

    erased = Agent.load(root, device="cpu")
    for name, blob in _blob_tensors(root).items():
        assert not _holds_magic(blob), f"{name} keeps the speaker's data"
        assert not _holds_row(blob, style), f"{name} keeps the speaker's style row"
        assert not _holds_row(blob, classify), f"{name} keeps the speaker's classifier row"
    for path in [root / MANIFEST, *(root / VERSIONS).iterdir()]:
        text = path.read_text()
        assert SECRET not in text and "secret recordings" not in text, path
    actions = [h["action"] for h in erased.history]
    assert actions == ["pretrain", "learn (erased)", "learn oliver", "forget (erased)", "erase"]
    # Everyone else intact: the same speakers, generating exactly as before, in every version.
    assert erased.registry.names() == ["lec_cosmic", "oliver"]
    for name, poses in _outputs(erased, features).items():
        np.testing.assert_array_equal(poses, others[name], err_msg=name)
    for record in erased.history:
        old = Agent.load(root, version=record["version"])
        assert SECRET not in old.registry and SECRET not in old.memory
    assert Agent.load(root, version=3).registry.names() == ["lec_cosmic", "oliver"]
    assert collect_garbage(root).count == 0  # the erase already removed the old files


def test_erase_is_refused_for_an_unknown_speaker_and_changes_nothing(secret_agent):
    root = secret_agent.path
    head = (root / MANIFEST).read_bytes()
    with pytest.raises(UnknownSpeakerError, match="in no version"):
        secret_agent.forget_speaker("nobody", erase=True)
    assert (root / MANIFEST).read_bytes() == head and SECRET in secret_agent.registry


def test_erase_refuses_a_speaker_another_was_blended_from(secret_agent, tiny_corpus):
    agent = secret_agent
    agent.learn_speaker("a", tiny_corpus.targets[2].train.subset(1), "adapter", **QUICK)
    agent.learn_speaker("b", tiny_corpus.targets[3].train.subset(1), "adapter", **QUICK)
    agent.blend_speakers("ab", "a", "b")
    version = agent.version
    with pytest.raises(ConfigError, match="'ab' .*blended from 'a'"):
        agent.forget_speaker("a", erase=True)
    assert agent.version == version and "a" in agent.registry


def test_erase_in_memory_and_refused_when_the_directory_changed(secret_agent):
    root = secret_agent.path
    detached = copy.deepcopy(secret_agent)
    detached.path = None
    detached._store._pending = {
        name: (root / BLOBS / name).read_bytes() for name in read_manifest(root).checksums
    }
    detached.forget_speaker(SECRET, erase=True)
    assert all(not _holds_magic(load_safetensors(b)) for b in detached._store._pending.values())
    assert [h["action"] for h in detached.history][-1] == "erase"

    stale = Agent.load(root)
    Agent.load(root).rollback(1)
    with pytest.raises(AgentStorageError, match="changed on disk"):
        stale.forget_speaker(SECRET, erase=True)
    assert SECRET in stale.registry


def test_forget_erase_command(secret_agent):
    root = secret_agent.path
    result = runner.invoke(app, ["forget", str(root), SECRET, "--erase"])
    assert result.exit_code == 0, result.output
    assert f"erased '{SECRET}' from every version" in result.stdout
    assert all(not _holds_magic(t) for t in _blob_tensors(root).values())


# -- the manifest as per-version records ------------------------------------------------------


def _as_format_1(root: Path) -> None:
    """Rewrite a directory in the format before per-version records (one whole manifest)."""
    manifest = read_manifest(root)
    raw = manifest.model_dump(mode="json")
    raw["format_version"] = 1
    (root / MANIFEST).write_text(json.dumps(raw, indent=2, sort_keys=True))
    shutil.rmtree(root / VERSIONS)


def test_a_format_1_directory_loads_and_its_first_commit_migrates_it(secret_agent):
    root = secret_agent.path
    history = secret_agent.history
    _as_format_1(root)
    old = Agent.load(root)
    assert old.history == history
    old.rollback(2)
    assert json.loads((root / MANIFEST).read_text())["format_version"] == 2
    assert len(list((root / VERSIONS).iterdir())) == len(history) + 1
    assert Agent.load(root).history[:-1] == history
    for record in history:
        Agent.load(root, version=record["version"])


def test_a_commit_writes_one_version_file_and_a_small_head(secret_agent):
    root = secret_agent.path
    before = {p.name: p.stat().st_mtime_ns for p in (root / VERSIONS).iterdir()}
    secret_agent.rollback(1)
    after = {p.name: p.stat().st_mtime_ns for p in (root / VERSIONS).iterdir()}
    assert len(after) == len(before) + 1 and all(after[k] == v for k, v in before.items())
    assert (root / MANIFEST).stat().st_size < 120 * len(after) + 200


def test_a_tampered_or_missing_version_file_is_named(secret_agent):
    root = secret_agent.path
    name = json.loads((root / MANIFEST).read_text())["versions"][1]
    path = root / VERSIONS / name
    path.write_text(path.read_text().replace("replay", "finetune"))
    with pytest.raises(AgentStorageError, match=f"{VERSIONS}/{name} does not match its checksum"):
        Agent.load(root)
    path.unlink()
    with pytest.raises(AgentStorageError, match=f"{VERSIONS}/{name} is missing"):
        Agent.load(root)
    head = json.loads((root / MANIFEST).read_text())
    head["versions"][1] = "../../etc/passwd"
    (root / MANIFEST).write_text(json.dumps(head))
    with pytest.raises(AgentStorageError, match="not a version file name"):
        Agent.load(root)
