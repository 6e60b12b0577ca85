"""Is a learned speaker's held-out motion early or late against the truth?

Learns each target of the default synthetic corpus from a benchmark's source (single learns,
the strategy's defaults, the 2-minute subset of ``--seed``) and scores its held-out windows
with the generated poses shifted in time: PCK of generated frame ``t`` against true frame
``t + k`` over the frames both windows hold, for ``k`` in ``-max..+max`` (positive ``k``: the
generated motion comes ``k`` frames early). A generator whose strokes come at the speaker's lag
peaks at ``k = 0``; one that kept the source speaker's lag peaks elsewhere, and a per-speaker
time shift would then be a cheap fix. The median pose does not depend on ``k`` and is printed
for reference.

Usage::

    OMP_NUM_THREADS=1 python bench/bench_lag.py --source runs/s22/plain/source --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from personalize import Agent, metrics, synthetic  # noqa: E402
from personalize.baselines import median_baseline  # noqa: E402
from personalize.evaluation import scored_poses  # noqa: E402


def shifted_pck(pred: np.ndarray, true: np.ndarray, k: int) -> float:
    """PCK of ``pred`` frame ``t`` against ``true`` frame ``t + k`` (both ``(N, T, 52, 2)``)."""
    t = pred.shape[1]
    if k >= 0:
        return metrics.pck(pred[:, : t - k], true[:, k:])
    return metrics.pck(pred[:, -k:], true[:, : t + k])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="a saved source agent")
    parser.add_argument("--strategy", default="adapter")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--max-shift", type=int, default=8)
    parser.add_argument("--json", type=Path, default=None, help="write every curve here")
    args = parser.parse_args(argv)

    corpus = synthetic.make_corpus(seed=0)
    source = Agent.load(args.source, device="cpu")
    shifts = list(range(-args.max_shift, args.max_shift + 1))
    records = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        for target in corpus.targets:
            agent = copy.deepcopy(source)
            agent.path = None
            subset = target.train.subset(minutes=2, seed=seed)
            torch.manual_seed(seed)
            agent.learn_speaker(target.name, subset, strategy=args.strategy, seed=seed,
                                holdout=0.0)  # fmt: skip
            row = agent.registry.get(target.name).row
            windows, pred = scored_poses(
                agent.model, agent.stats, target.test, row, agent.generator_for(target.name)
            )
            curve = [shifted_pck(pred, windows.poses, k) for k in shifts]
            median_pck = metrics.pck(median_baseline(subset, target.test), windows.poses)
            best = shifts[int(np.argmax(curve))]
            records.append({"speaker": target.name, "seed": seed, "shifts": shifts,
                            "pck": curve, "median_pck": median_pck})  # fmt: skip
            zero, early, late = (curve[shifts.index(k)] for k in (0, 4, -4))
            print(
                f"{target.name:10s} seed {seed}: PCK at k=0 {zero:.3f}, best k {best:+d} "
                f"({max(curve):.3f}, +{max(curve) - zero:.3f}); k=-4 {late:.3f}, "
                f"k=+4 {early:.3f}; median pose {median_pck:.3f}",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
