"""A killed ``add-speaker`` leaves the previous version intact; concurrent ones serialize."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from personalize.storage import agent_lock

CORPUS = dict(seed=0, source_minutes=1.0, target_minutes=2.5, test_minutes=1.0, num_targets=3)


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def _start(agent: Path, name: str, data: Path, iterations: int, log: Path) -> subprocess.Popen:
    """``personalize add-speaker`` as a subprocess, stderr to ``log``."""
    args = [sys.executable, "-m", "personalize.cli", "add-speaker", str(agent), name]
    args += ["--data", str(data), "--strategy", "finetune", "--iterations", str(iterations)]
    with open(log, "w") as stderr:
        return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=stderr, env=_env())


def _wait_for(log: Path, marker: str, proc: subprocess.Popen, timeout: float = 180) -> None:
    deadline = time.monotonic() + timeout
    while marker not in log.read_text():
        if proc.poll() is not None:
            pytest.fail(f"add-speaker ended early (rc {proc.returncode}): {log.read_text()}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no {marker!r} after {timeout} s: {log.read_text()}")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    from personalize import synthetic

    path = tmp_path_factory.mktemp("crash-data") / "data"
    return synthetic.write_corpus(synthetic.make_corpus(**CORPUS), path)


@pytest.fixture
def agent_dir(tiny_agent_dir, tmp_path) -> Path:
    return Path(shutil.copytree(tiny_agent_dir, tmp_path / "agent"))


def _outputs(agent, features: np.ndarray) -> dict[str, np.ndarray]:
    return {n: agent.generate(features=features, speaker=n) for n in agent.registry.names()}


def test_sigkill_mid_training_leaves_the_previous_version(agent_dir, data_dir, tiny_corpus):
    from personalize import Agent

    agent = Agent.load(agent_dir)
    exp = tiny_corpus.targets[0].train.subset(minutes=1, seed=0)
    agent.learn_speaker("oliver", exp, "finetune", iterations=10)
    features = tiny_corpus.targets[1].test.clips[0].audio[:1500]
    before = _outputs(agent, features)
    version, names = agent.version, agent.registry.names()
    manifest = (agent_dir / "manifest.json").read_bytes()

    log = agent_dir.parent / "kill.log"
    proc = _start(agent_dir, "maher", data_dir, 200_000, log)
    try:
        _wait_for(log, "learning 'maher'", proc)  # printed under the lock, just before training
        time.sleep(3.0)  # well inside the training loop
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL

    assert (agent_dir / "manifest.json").read_bytes() == manifest
    after = Agent.load(agent_dir)
    assert after.version == version and after.registry.names() == names == ["lec_cosmic", "oliver"]
    for name, poses in _outputs(after, features).items():
        np.testing.assert_array_equal(poses, before[name], err_msg=name)
    for record in after.history:  # every version still loads (checksums verified)
        Agent.load(agent_dir, version=record["version"])
    with agent_lock(agent_dir, timeout=5):  # the kill released the lock
        pass
    after.learn_speaker("maher", tiny_corpus.targets[1].train.subset(1), "finetune", iterations=5)
    assert Agent.load(agent_dir).registry.names() == ["lec_cosmic", "oliver", "maher"]


def test_two_concurrent_add_speakers_both_land(agent_dir, data_dir):
    from personalize import Agent

    logs = [agent_dir.parent / f"{n}.log" for n in ("oliver", "maher")]
    procs = [
        _start(agent_dir, name, data_dir, 30, log)
        for name, log in zip(("oliver", "maher"), logs, strict=True)
    ]
    try:
        codes = [p.wait(600) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert codes == [0, 0], [log.read_text() for log in logs]

    agent = Agent.load(agent_dir)
    assert sorted(agent.registry.names()) == ["lec_cosmic", "maher", "oliver"]
    assert agent.version == 3
    assert [h["action"].split()[0] for h in agent.history] == ["pretrain", "learn", "learn"]
    for record in agent.history:
        Agent.load(agent_dir, version=record["version"])  # checksums of every version hold
    rows = [s.row for s in agent.speakers]
    assert len(set(rows)) == 3


def test_agent_lock_is_reentrant_in_a_thread_and_exclusive_across_threads(tmp_path):
    from personalize.errors import AgentStorageError

    with agent_lock(tmp_path), agent_lock(tmp_path, timeout=0):
        errors: list[Exception] = []

        def other() -> None:
            try:
                with agent_lock(tmp_path, timeout=0.2):
                    pass
            except AgentStorageError as error:
                errors.append(error)

        thread = threading.Thread(target=other)
        thread.start()
        thread.join()
        assert errors and "locked by another process" in str(errors[0])
    with agent_lock(tmp_path, timeout=0):  # released after the outer block
        pass


def test_a_stale_save_does_not_drop_another_process_commit(agent_dir):
    """Issue 15.2: ``save`` onto its own directory refuses when another process committed."""
    from personalize import Agent
    from personalize.errors import AgentStorageError

    stale = Agent.load(agent_dir)
    script = (
        "import sys; from personalize import Agent; "
        "Agent.load(sys.argv[1], device='cpu').rollback(1); print('committed')"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, str(agent_dir)], env=_env(), capture_output=True,
        text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0 and "committed" in done.stdout, done.stderr[-2000:]
    manifest = (agent_dir / "manifest.json").read_bytes()
    with pytest.raises(AgentStorageError, match="changed on disk"):
        stale.save(agent_dir)
    assert (agent_dir / "manifest.json").read_bytes() == manifest
    assert Agent.load(agent_dir).history[-1]["action"] == "rollback to 1"
