"""How many bytes does each commit write to an agent's history, and how large is it at 100
versions? (issue 15.6)

Builds a tiny agent (one pretraining iteration: the weights do not matter here), then commits
until it has ``--versions`` versions: ``--speakers`` speakers learned (finetune, one iteration,
nothing held out), then forget/rollback pairs, as an app's agent changes over time. After each
commit it counts the history bytes written (new version files and the head; blobs apart) and
what the single ``manifest.json`` of format 1 would have been, which was rewritten whole on
every commit. Prints one JSON line per 10 versions and a summary.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_manifest.py [--versions 100] [--speakers 10]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from personalize import Agent, synthetic
from personalize.storage import BLOBS, MANIFEST, VERSIONS, read_manifest


def _files(root: Path) -> dict[str, int]:
    history = [root / MANIFEST, *(root / VERSIONS).glob("*.json")]
    return {str(p.relative_to(root)): p.stat().st_size for p in history}


def _format_1_bytes(root: Path) -> int:
    """The size of the format-1 manifest of the same history (what each commit rewrote)."""
    manifest = read_manifest(root).model_dump(mode="json")
    manifest["format_version"] = 1
    return len(json.dumps(manifest, indent=2, sort_keys=True).encode())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--versions", type=int, default=100)
    parser.add_argument("--speakers", type=int, default=10)
    args = parser.parse_args()
    torch.manual_seed(0)
    corpus = synthetic.make_corpus(
        seed=0, source_minutes=1.0, target_minutes=1.0, test_minutes=0.5, num_targets=1
    )
    experience = corpus.targets[0].train
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "agent"
        agent = Agent.pretrain(
            corpus.source.train, iterations=1, seed=0, device="cpu", keep_inputs_minutes=0
        )
        agent.save(root)
        seen = _files(root)
        per_commit, format_1 = [], []
        learned = 0
        while agent.version < args.versions:
            if learned < args.speakers:
                learned += 1
                agent.learn_speaker(
                    f"speaker {learned}", experience, "finetune", iterations=1, holdout=0
                )
            elif agent.registry.speakers[-1].name.startswith("speaker"):
                agent.forget_speaker(agent.registry.speakers[-1].name)
            else:
                agent.rollback(agent.version - 1)
            now = _files(root)
            per_commit.append(sum(s for f, s in now.items() if seen.get(f) != s))
            format_1.append(_format_1_bytes(root))
            seen = now
            if agent.version % 10 == 0:
                print(json.dumps({
                    "version": agent.version, "written": per_commit[-1],
                    "head": now[MANIFEST], "history_total": sum(now.values()),
                    "format_1_manifest": format_1[-1],
                }), flush=True)  # fmt: skip
        now = _files(root)
        blobs = sum(p.stat().st_size for p in (root / BLOBS).iterdir())
        summary = {
            "versions": agent.version,
            "speakers_learned": learned,
            "written_per_commit_mean": round(sum(per_commit) / len(per_commit)),
            "written_per_commit_max": max(per_commit),
            "head_bytes": now[MANIFEST],
            "history_bytes_total": sum(now.values()),
            "written_total": sum(per_commit),
            "format_1_manifest_at_end": format_1[-1],
            "format_1_written_total": sum(format_1),
            "blobs_bytes": blobs,
            "seconds": round(time.perf_counter() - start, 1),
        }
    print(json.dumps({"summary": summary}), flush=True)


if __name__ == "__main__":
    main()
