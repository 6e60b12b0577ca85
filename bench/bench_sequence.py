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

``--blends`` makes the sequence with each cross-fade length (``generate_sequence``'s
``blend``: 32 blends every frame of two windows, the scheme of 0.1.0; the default is
:data:`~personalize.inference.CROSSFADE_BLEND`). Blending averages two windows, which smooths
motion away; a short blend could instead make seams jump, so the script also prints the 99th
percentile of the clips' frame-to-frame speed and acceleration (mean over joints, pose units
per frame) beside the truth's.

Usage::

    python bench/bench_sequence.py --source runs/synthetic-2min/source \
        [--strategy adapter] [--speakers chemistry,maher,oliver,ytch_prof] [--blends 32,8] \
        [--json out.json]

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
from personalize.inference import CROSSFADE_BLEND, generate_for_windows, generate_sequence
from personalize.metrics import pck

POSITIONS = ((0, 8), (8, 24), (24, 40), (40, 56), (56, 64))
"""Frame ranges inside a 64-frame window for the by-position PCK."""


def both_ways(
    agent: Agent, name: str, test, blend: int | None = CROSSFADE_BLEND
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """``(N, 64, 52, 2)`` poses of the evaluation windows, made independently and cut from
    the cross-faded sequence of each held-out clip, and those whole clips."""
    row, generator = agent.registry.get(name).row, agent.generator_for(name)
    windows = evaluation_windows(test)
    independent = generate_for_windows(agent.model, agent.stats, windows, row, generator)
    clips = [
        generate_sequence(agent.model, agent.stats, c.audio, row, None, generator, blend)
        for c in test.clips
    ]
    sequence = np.stack([clips[c][s : s + WINDOW] for c, s in test.chunks(WINDOW)])
    return independent, sequence, clips


def motion_p99(clips: list[np.ndarray]) -> dict[str, float]:
    """99th percentile of frame-to-frame speed and acceleration over whole clips (pose units
    per frame, the mean over joints): a seam that jumps shows up in the top percentile."""
    speed = np.concatenate([np.linalg.norm(np.diff(c, axis=0), axis=-1).mean(-1) for c in clips])
    accel = np.concatenate([np.linalg.norm(np.diff(c, 2, axis=0), axis=-1).mean(-1) for c in clips])
    return {
        "speed_p99": float(np.percentile(speed, 99)),
        "accel_p99": float(np.percentile(accel, 99)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="a saved source agent")
    parser.add_argument("--strategy", default="adapter")
    parser.add_argument("--speakers", default="oliver,maher,chemistry,ytch_prof")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--blends", default=str(CROSSFADE_BLEND),
                        help="comma-separated cross-fade lengths of the sequence")  # fmt: skip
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
            windows = evaluation_windows(target.test)
            blends = [int(b) for b in args.blends.split(",")]
            made = {b: both_ways(agent, name, target.test, b) for b in blends}
            independent = made[blends[0]][0]
            ways = {"independent": independent} | {f"sequence-{b}": made[b][1] for b in blends}
            scores = {
                way: score_windows(poses, windows, agent.stats) for way, poses in ways.items()
            }
            for b in blends:
                scores[f"sequence-{b}"].update(motion_p99(made[b][2]))
            base = baseline_scores(train, target.test, agent.stats)
        truth = windows.poses
        by_position = {
            way: {f"{a}-{b}": pck(poses[:, a:b], truth[:, a:b]) for a, b in POSITIONS}
            for way, poses in ways.items()
        }
        results[name] = {
            **scores,
            "truth": motion_p99([c.poses for c in target.test.clips]),
            "median": base["median"],
            "retrieval": base["retrieval"],
            "pck_by_position": by_position,
        }
        print(f"{name} ({args.strategy}, seed {args.seed})")
        for way in ways:
            s = scores[way]
            where = " ".join(f"{k} {v:.3f}" for k, v in by_position[way].items())
            motion = (f"  speed/accel p99 {s['speed_p99']:.1f}/{s['accel_p99']:.1f}"
                      if "speed_p99" in s else "")  # fmt: skip
            print(
                f"  {way:12s} PCK {s['pck']:.3f}  diversity {s['diversity']:.3f}  grounding "
                f"{s['grounding_pck']:.3f}  FID {s['fid']:.1f}  W1 accel {s['w1_accel']:.0f}"
                f"{motion}  | PCK by frame: {where}"
            )
        truth_motion = results[name]["truth"]
        print(f"  truth speed/accel p99 {truth_motion['speed_p99']:.1f}/"
              f"{truth_motion['accel_p99']:.1f}")  # fmt: skip
        print(f"  median PCK {base['median']['pck']:.3f}, retrieval {base['retrieval']['pck']:.3f}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
