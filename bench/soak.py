"""Crash-and-fuzz soak of an agent directory (issue 15; not run in CI).

Part 1, kills: ``--kills`` times, one random command (``add-speaker`` with a few adapter
iterations, ``forget``, ``forget --erase``, ``rollback``, ``import-speaker``, ``gc``) runs as a
subprocess on a tiny agent and gets SIGKILL after a random delay (some finish first; both are
counted). After each one the agent must load, its current version must be the one before or a
complete new one, every version must load with every blob checksum verified, the lock must be
free, and ``collect_garbage`` must leave every version loadable.

Part 2, fuzzing: for ``--minutes``, random mutations (bit flips, truncations, JSON values
swapped for other types, huge numbers, deep nesting) of the head, a version file, a registry
and a speaker pack are fed to ``read_manifest``, ``Agent.load``, ``Registry`` and
``read_pack``. Every outcome must be a valid result or a ``PersonalizeError``; anything else
is a finding (type and message printed, deduplicated).

    OMP_NUM_THREADS=1 .venv/bin/python bench/soak.py --kills 10 --minutes 1 [--seed 0]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from personalize import Agent, synthetic
from personalize.errors import PersonalizeError
from personalize.packs import read_pack
from personalize.registry import Registry
from personalize.storage import (
    MANIFEST,
    VERSIONS,
    agent_lock,
    collect_garbage,
    read_manifest,
    sha256_bytes,
)

ITERATIONS = 40
"""Adapter iterations of each add-speaker: long enough to be killed in the middle."""


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "personalize.cli", *map(str, args)]


def _setup(work: Path) -> tuple[Path, Path, Path]:
    """A corpus on disk, a tiny agent with two adapter speakers, and a pack of one of them."""
    corpus = synthetic.make_corpus(
        seed=0, source_minutes=1.0, target_minutes=1.0, test_minutes=0.5, num_targets=2
    )
    data = synthetic.write_corpus(corpus, work / "data")
    agent = Agent.pretrain(
        corpus.source.train, iterations=2, seed=0, device="cpu", keep_inputs_minutes=0
    )
    agent.save(work / "agent")
    for target in corpus.targets:
        exp = target.train.subset(minutes=0.5, seed=0)
        agent.learn_speaker(target.name, exp, "adapter", iterations=2, holdout=0)
    pack = agent.export_speaker(corpus.targets[0].name, work / "speaker.safetensors")
    return work / "agent", data, pack


def _command(rng: random.Random, root: Path, data: Path, pack: Path, n: int) -> list[str]:
    agent = Agent.load(root, device="cpu")
    source, names = agent.registry.names()[0], agent.registry.names()[1:]  # the source stays
    ops = ["add", "add", "rollback", "gc", "import"] + (["forget", "erase"] if names else [])
    op = rng.choice(ops)
    if op == "add":
        targets = sorted(p.name for p in data.iterdir() if (p / "train").is_dir())
        target = rng.choice([t for t in targets if t != source])
        args = ["add-speaker", root, f"soak {n}", "--data", data / target / "train"]
        return _cli(*args, "--strategy", "adapter", "--iterations", ITERATIONS, "--minutes", 0)
    if op == "rollback":
        return _cli("rollback", root, rng.randint(1, agent.version))
    if op == "gc":
        return _cli("gc", root)
    if op == "import":
        return _cli("import-speaker", root, pack, "--name", f"import {n}")
    name = rng.choice(names)
    return _cli("forget", root, name, *(["--erase"] if op == "erase" else []))


def _check(root: Path, before: int) -> str | None:
    """None if the agent is whole after a kill, else what is wrong."""
    try:
        agent = Agent.load(root, device="cpu")
        if agent.version not in (before, before + 1):
            return f"version {agent.version} after {before}"
        for record in agent.history:  # every blob of every version, checksums verified
            Agent.load(root, version=record["version"], device="cpu")
        with agent_lock(root, timeout=5):
            pass
        collect_garbage(root)
        for record in Agent.load(root, device="cpu").history:
            Agent.load(root, version=record["version"], device="cpu")
    except Exception as err:  # noqa: BLE001 - any failure is the finding
        return f"{type(err).__name__}: {err}"
    return None


def kills(work: Path, count: int, rng: random.Random) -> dict[str, object]:
    root, data, pack = _setup(work)
    counts: Counter[str] = Counter()
    failures = []
    for n in range(count):
        before = Agent.load(root, device="cpu").version
        args = _command(rng, root, data, pack, n)
        op = args[3] + (" --erase" if "--erase" in args else "")
        proc = subprocess.Popen(
            args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env(), text=True
        )
        time.sleep(rng.uniform(0.5, 8.0))  # start-up alone takes about 2 s
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            counts["killed while running"] += 1
            counts[f"killed: {op}"] += 1
        else:
            counts["finished before the kill"] += 1
            counts[f"rc {proc.returncode}: {op}"] += 1
        proc.wait(60)
        problem = _check(root, before)
        counts["agent whole afterwards" if problem is None else "agent damaged"] += 1
        if problem is not None:
            failures.append({"command": " ".join(args[3:]), "problem": problem})
    return {"kills": count, **dict(sorted(counts.items())), "failures": failures}


# -- fuzzing --------------------------------------------------------------------------------


def _mutate_value(rng: random.Random, value: object, depth: int = 0) -> object:
    choices = [
        None, True, -1, 0, 2**63, -(2**63), 1e308, float("nan"), "", "x" * 10_000, [], {},
        "../../etc/passwd", "\x00", [[[]]], {"a": {"b": {}}},
    ]  # fmt: skip
    if isinstance(value, dict) and value and rng.random() < 0.7 and depth < 8:
        key = rng.choice(list(value))
        if rng.random() < 0.1:
            return {k: v for k, v in value.items() if k != key}
        return {**value, key: _mutate_value(rng, value[key], depth + 1)}
    if isinstance(value, list) and value and rng.random() < 0.7 and depth < 8:
        i = rng.randrange(len(value))
        if rng.random() < 0.1:
            return value[:i] + value[i + 1 :]
        return value[:i] + [_mutate_value(rng, value[i], depth + 1)] + value[i + 1 :]
    if isinstance(value, int | float) and not isinstance(value, bool) and rng.random() < 0.5:
        return value * rng.choice([-1, 10**12, 1e30, 0])
    return rng.choice(choices)


def _mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    kind = rng.randrange(4)
    if kind == 0 and data:
        out = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
        return bytes(out)
    if kind == 1:
        return data[: rng.randrange(len(data) + 1)]
    if kind == 2:
        return b"[" * rng.choice([10, 1000, 100_000]) + b"]" * rng.choice([0, 10])
    return bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))


def fuzz(work: Path, minutes: float, rng: random.Random) -> dict[str, object]:
    root = Path(shutil.copytree(work / "agent", work / "fuzz-base"))
    head = json.loads((root / MANIFEST).read_text())
    version_name = head["versions"][-1]
    version = json.loads((root / VERSIONS / version_name).read_text())
    registry = version["record"]["registry"]
    pack = (work / "speaker.safetensors").read_bytes()
    counts: Counter[str] = Counter()
    findings: dict[str, str] = {}
    deadline = time.monotonic() + minutes * 60
    target = work / "fuzz-case"
    while time.monotonic() < deadline:
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(root, target)
        which = rng.choice(["head", "version", "registry", "pack"])
        try:
            if which == "head":
                data = (
                    _mutate_bytes(rng, (root / MANIFEST).read_bytes())
                    if rng.random() < 0.4
                    else json.dumps(_mutate_value(rng, copy.deepcopy(head))).encode()
                )
                (target / MANIFEST).write_bytes(data)
                read_manifest(target)
                Agent.load(target, device="cpu")
            elif which == "version":
                # a version file that matches its checksum: the head names the mutated file
                text = json.dumps(_mutate_value(rng, copy.deepcopy(version)))
                name = f"{version['record']['version']}-{sha256_bytes(text.encode())}.json"
                (target / VERSIONS / name).write_text(text)
                (target / MANIFEST).write_text(
                    json.dumps({**head, "versions": [*head["versions"][:-1], name]})
                )
                Agent.load(target, device="cpu")
            elif which == "registry":
                Registry.model_validate_json(json.dumps(_mutate_value(rng, registry)))
            else:
                (target / "pack.safetensors").write_bytes(_mutate_bytes(rng, pack))
                read_pack(target / "pack.safetensors")
            counts[f"{which}: accepted"] += 1
        except PersonalizeError:
            counts[f"{which}: refused with a PersonalizeError"] += 1
        except ValueError as err:  # pydantic's ValidationError from Registry directly
            if which == "registry" and type(err).__name__ == "ValidationError":
                counts[f"{which}: refused by validation"] += 1
            else:
                counts[f"{which}: FINDING"] += 1
                findings.setdefault(f"{which}: {type(err).__name__}", str(err)[:300])
        except Exception as err:  # noqa: BLE001 - anything else is a finding
            counts[f"{which}: FINDING"] += 1
            findings.setdefault(f"{which}: {type(err).__name__}", str(err)[:300])
    return {
        "minutes": minutes,
        "inputs": sum(counts.values()),
        **dict(sorted(counts.items())),
        "findings": findings,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--minutes", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        print(json.dumps({"kills": kills(work, args.kills, rng)}, indent=1), flush=True)
        print(json.dumps({"fuzz": fuzz(work, args.minutes, rng)}, indent=1), flush=True)
    print(json.dumps({"seconds": round(time.perf_counter() - start, 1)}), flush=True)


if __name__ == "__main__":
    main()
