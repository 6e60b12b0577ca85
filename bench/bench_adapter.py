"""Adapter strategy numbers (issue 7): learning time, bytes per speaker, generation overhead,
parallel versus sequential learning of 8 speakers, and the quality curve behind the defaults.

    python bench/bench_adapter.py cost [--source DIR]  # time, bytes, overhead (default settings)
    python bench/bench_adapter.py parallel --workers 2 # 8 speakers, sequential vs 2 workers
    python bench/bench_adapter.py curve                # PCK vs iterations for ranks 2/4/8

Uses the default synthetic corpus (seed 0; 8 targets for ``parallel``) and the cached default
source model of bench/common.py, on the CPU.
"""

from __future__ import annotations

import argparse
import copy
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import Checkpoints, add_source_option, default_source, source_agent  # noqa: E402

from personalize import synthetic  # noqa: E402


def _timed(fn, repeat: int = 7) -> float:
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def cost(args) -> None:
    agent = source_agent(args.source, verbose=True)
    corpus = synthetic.make_corpus(seed=0)
    target = corpus.targets[0]
    exp = target.train.subset(minutes=2, seed=0)
    report = agent.learn_speaker(target.name, exp, strategy="adapter")
    with tempfile.TemporaryDirectory() as tmp:
        pack = agent.export_speaker(target.name, Path(tmp) / "pack.safetensors")
        pack_bytes = pack.stat().st_size
    features = np.concatenate([c.audio for c in target.test.clips])[: 60 * 100]
    source = agent.speakers[0].name
    base = _timed(lambda: agent.generate(features=features, speaker=source))
    adapted = _timed(lambda: agent.generate(features=features, speaker=target.name))
    print(json.dumps({
        "learn_seconds": round(report.seconds, 1),
        "iterations": report.iterations,
        "heldout_pck": report.metrics.get("pck"),
        "adapter_bytes": agent.registry.get(target.name).adapter_bytes,
        "pack_file_bytes": pack_bytes,
        "generate_60s_base_s": round(base, 4),
        "generate_60s_adapter_s": round(adapted, 4),
        "overhead_percent": round(100 * (adapted / base - 1), 1),
    }))  # fmt: skip


def parallel(args) -> None:
    from personalize.packs import add_speakers

    source = default_source()
    corpus = synthetic.make_corpus(seed=0, num_targets=8, target_minutes=2.5, test_minutes=1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "data"
        synthetic.write_corpus(corpus, data)
        shutil.rmtree(data / corpus.source.name)
        seq_agent = copy.deepcopy(source)
        seq_agent.path = None
        from personalize.data.speaker_dir import load_speaker

        start = time.perf_counter()
        for t in sorted(t.name for t in corpus.targets):
            seq_agent.learn_speaker(t, load_speaker(data, t, "train"), strategy="adapter")
        sequential = time.perf_counter() - start
        agent_dir = tmp / "agent"
        source.save(agent_dir)
        start = time.perf_counter()
        add_speakers(agent_dir, data, workers=args.workers)
        par = time.perf_counter() - start
    print(json.dumps({"speakers": 8, "sequential_s": round(sequential, 1),
                      f"workers_{args.workers}_s": round(par, 1),
                      "speedup": round(sequential / par, 2)}))  # fmt: skip


def curve(args) -> None:
    source = default_source()
    corpus = synthetic.make_corpus(seed=0)
    at = [int(x) for x in args.at.split(",")]
    targets = corpus.targets[: args.targets]
    for rank in [int(r) for r in args.ranks.split(",")]:
        points: dict[int, list[float]] = {n: [] for n in at}
        for target in targets:
            agent = copy.deepcopy(source)
            agent.path = None
            exp = target.train.subset(minutes=2, seed=0)
            check = Checkpoints(at, target.test, agent.stats, agent.model.config.num_speakers)
            agent.learn_speaker(target.name, exp, strategy="adapter", rank=rank,
                                iterations=max(at), holdout=0, plugins=[check])  # fmt: skip
            for p in check.points:
                points[p["iterations"]].append(p["pck"])
        for n, pcks in points.items():
            row = {"rank": rank, "iterations": n, "targets": len(targets),
                   "mean_test_pck": round(float(np.mean(pcks)), 4)}  # fmt: skip
            print(json.dumps(row), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    k = sub.add_parser("cost")
    add_source_option(k)
    p = sub.add_parser("parallel")
    p.add_argument("--workers", type=int, default=2)
    c = sub.add_parser("curve")
    c.add_argument("--ranks", default="2,4,8")
    c.add_argument("--at", default="100,200,300,600")
    c.add_argument("--targets", type=int, default=2, help="first N target speakers")
    args = parser.parse_args()
    {"cost": cost, "parallel": parallel, "curve": curve}[args.what](args)


if __name__ == "__main__":
    main()
