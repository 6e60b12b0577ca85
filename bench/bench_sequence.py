"""Does the benchmark score what a user gets? Independent windows against generate()'s path.

The benchmark and ``Agent.evaluate`` make every non-overlapping 64-frame held-out window on
its own (``generate_for_windows``); ``Agent.generate`` makes a whole clip from windows that
overlap by half, cross-faded with a triangular weight (``generate_sequence``), so that most
frames come from the middle of a window. If a window's edge frames were much worse than its
middle (less audio context on one side), the benchmark would understate the product. This
script learns each target speaker from a saved source agent (the benchmark's 2-minute subset
of ``--seed``), makes its held-out clips both ways and scores both on the same windows
(:func:`personalize.evaluation.score_windows`), beside the median and retrieval baselines, and
prints PCK by position inside the window for both.

Usage::

    python bench/bench_sequence.py --source runs/synthetic-2min/source \
        [--strategy adapter] [--speakers chemistry,maher,oliver,ytch_prof] [--json out.json]

The source folder is copied first; it is never changed. Synthetic corpus only.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from personalize import Agent, synthetic
from personalize.baselines import baseline_scores
from personalize.data.experience import WINDOW
from personalize.evaluation import evaluation_windows, score_windows
from personalize.inference import generate_for_windows, generate_sequence
from personalize.metrics import pck

POSITIONS = ((0, 8), (8, 24), (24, 40), (40, 56), (56, 64))
"""Frame ranges inside a 64-frame window for the by-position PCK."""


def both_ways(agent: Agent, name: str, test) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 64, 52, 2)`` poses of the evaluation windows, made independently and cut from
    the cross-faded sequence of each held-out clip."""
    row, generator = agent.registry.get(name).row, agent.generator_for(name)
    windows = evaluation_windows(test)
    independent = generate_for_windows(agent.model, agent.stats, windows, row, generator)
    clips = [
        generate_sequence(agent.model, agent.stats, c.audio, row, None, generator)
        for c in test.clips
    ]
    sequence = np.stack([clips[c][s : s + WINDOW] for c, s in test.chunks(WINDOW)])
    return independent, sequence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="a saved source agent")
    parser.add_argument("--strategy", default="adapter")
    parser.add_argument("--speakers", default="oliver,maher,chemistry,ytch_prof")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    corpus = synthetic.make_corpus(seed=0)
    targets = {t.name: t for t in corpus.targets}
    results = {}
    for name in args.speakers.split(","):
        torch.manual_seed(args.seed)
        target = targets[name]
        train = target.train.subset(minutes=2, seed=args.seed)
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / "agent"
            shutil.copytree(args.source, copy, ignore=shutil.ignore_patterns(".lock"))
            agent = Agent.load(copy)
            agent.learn_speaker(name, train, args.strategy, holdout=0, seed=args.seed)
            independent, sequence = both_ways(agent, name, target.test)
            windows = evaluation_windows(target.test)
            scores = {
                "independent": score_windows(independent, windows, agent.stats),
                "sequence": score_windows(sequence, windows, agent.stats),
            }
            base = baseline_scores(train, target.test, agent.stats)
        truth = windows.poses
        by_position = {
            way: {f"{a}-{b}": pck(poses[:, a:b], truth[:, a:b]) for a, b in POSITIONS}
            for way, poses in (("independent", independent), ("sequence", sequence))
        }
        results[name] = {
            **scores,
            "median": base["median"],
            "retrieval": base["retrieval"],
            "pck_by_position": by_position,
        }
        print(f"{name} ({args.strategy}, seed {args.seed})")
        for way in ("independent", "sequence"):
            s = scores[way]
            where = " ".join(f"{k} {v:.3f}" for k, v in by_position[way].items())
            print(
                f"  {way:11s} PCK {s['pck']:.3f}  diversity {s['diversity']:.2f}  grounding "
                f"{s['grounding_pck']:.3f}  FID {s['fid']:.1f}  | PCK by frame: {where}"
            )
        print(f"  median PCK {base['median']['pck']:.3f}, retrieval {base['retrieval']['pck']:.3f}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
