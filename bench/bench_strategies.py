"""Strategy benchmarks: the quality-vs-iterations curve of cdiffgan, and every strategy's cost.

    python bench/bench_strategies.py curve      # cdiffgan held-out PCK/FID at checkpoints up to
                                                # the published 4000-iteration schedule
    python bench/bench_strategies.py cost       # time and memory per speaker of every strategy
    python bench/bench_strategies.py profile    # cProfile of learning the second speaker

Both use the default synthetic corpus (seed 0), the default cpu source model (cached by
bench/common.py) and 2-minute experiences, on the CPU.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import Checkpoints, default_source  # noqa: E402

from personalize import synthetic  # noqa: E402


def curve(args) -> None:
    agent = default_source()
    corpus = synthetic.make_corpus(seed=0)
    target = corpus.targets[args.target]
    exp = target.train.subset(minutes=2, seed=0)
    at = [int(x) for x in args.at.split(",")]
    # The new speaker's row is the next one of the style table.
    checkpoints = Checkpoints(at, target.test, agent.stats, agent.model.config.num_speakers)
    source_scores = agent.evaluate(target.test, speaker=agent.speakers[0].name)
    print(json.dumps({"source_model": source_scores}))
    settings = json.loads(args.settings)
    agent.learn_speaker(target.name, exp, strategy=args.strategy, iterations=max(at), holdout=0,
                        plugins=[checkpoints], **settings)  # fmt: skip
    print(json.dumps({"strategy": args.strategy, "settings": settings, "target": target.name,
                      "curve": checkpoints.points}))  # fmt: skip


def cost(args) -> None:
    from personalize import strategies

    corpus = synthetic.make_corpus(seed=0)
    names = args.strategies.split(",") if args.strategies else sorted(strategies.available())
    for name in names:
        agent = default_source()  # a private on-disk copy per strategy: commits never collide
        rows = []
        for target in corpus.targets[:2]:
            exp = target.train.subset(minutes=2, seed=0)
            report = agent.learn_speaker(target.name, exp, strategy=name, holdout=0)
            record = agent.registry.get(target.name)
            rows.append({"speaker": target.name, "seconds": round(report.seconds, 1),
                         "iterations": report.iterations, "memory_kind": record.memory_kind,
                         "memory_bytes_speaker": record.memory_bytes,
                         "memory_bytes_total": report.memory_bytes})  # fmt: skip
        print(json.dumps({"strategy": name, "steps": rows}), flush=True)


def profile(args) -> None:
    import cProfile
    import pstats
    import time

    agent = default_source()
    corpus = synthetic.make_corpus(seed=0)
    first, second = corpus.targets[0], corpus.targets[1]
    agent.learn_speaker(first.name, first.train.subset(minutes=2, seed=0),
                        strategy=args.strategy, holdout=0, iterations=args.iterations)  # fmt: skip
    exp = second.train.subset(minutes=2, seed=0)
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.enable()
    agent.learn_speaker(second.name, exp, strategy=args.strategy, holdout=0,
                        iterations=args.iterations)  # fmt: skip
    profiler.disable()
    print(f"second speaker, {args.iterations} iterations: {time.perf_counter() - start:.1f} s")
    pstats.Stats(profiler).sort_stats("cumulative").print_stats(args.top)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    c = sub.add_parser("curve")
    c.add_argument("--strategy", default="cdiffgan")
    c.add_argument("--target", type=int, default=0)
    c.add_argument("--at", default="50,100,200,300,400,600,800,1000,1500,2000,3000,4000")
    c.add_argument("--settings", default="{}", help='strategy settings as JSON, e.g. {"lr": 1e-3}')
    k = sub.add_parser("cost")
    k.add_argument("--strategies", default="")
    p = sub.add_parser("profile")
    p.add_argument("--strategy", default="cdiffgan")
    p.add_argument("--iterations", type=int, default=150)
    p.add_argument("--top", type=int, default=30)
    args = parser.parse_args()
    torch.manual_seed(0)
    {"curve": curve, "cost": cost, "profile": profile}[args.what](args)


if __name__ == "__main__":
    main()
