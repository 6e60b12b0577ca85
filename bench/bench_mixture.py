"""Why the generator collapsed towards the mean pose, and what the mixture fix buys (issue 11).

Pretrains the default ``cpu`` source model on ``make_corpus(seed)``'s source speaker twice: with
the sub-generators mixed by the cluster classifier's predictions in training (the behaviour
before issue 11) and by the k-means labels of the target frames (Mix-StAGE's training). Each
model is scored on the source's held-out clips with generation mixing by H's softmax
(``soft``), by H's most likely mode (``hard``, with its one-hot weights averaged over 1, 3, 5
or 9 frames), and with noise at generation. Prints PCK, diversity ratio, FID, the W1 distances
of joint speed and acceleration (a per-frame mode switch shows up there as jitter) and beat
consistency beside the median-pose and truth rows.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_mixture.py [--seed 0] [--iterations N]

About 2 x 140 s on one idle core (pretraining dominates).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from personalize import Agent, metrics, synthetic
from personalize.baselines import median_baseline
from personalize.evaluation import evaluation_windows


def _scores(pred: np.ndarray, windows, stats) -> str:
    return (
        f"PCK {metrics.pck(pred, windows.poses):.3f}  "
        f"diversity {metrics.diversity_ratio(pred, windows.poses):.2f}  "
        f"FID {metrics.fid(pred, windows.poses, stats=stats):6.1f}  "
        f"W1 speed {metrics.w1_speed(pred, windows.poses):6.1f}  "
        f"W1 accel {metrics.w1_acceleration(pred, windows.poses):6.0f}  "
        f"BC {metrics.beat_consistency_poses(pred, windows.audio):.3f}"
    )


@torch.no_grad()
def _generate(
    agent: Agent, windows, mixture: str, noise_std: float = 0.0, smoothing: int = 1
) -> np.ndarray:
    gen = agent.model.generator
    update = {"mixture": mixture, "mixture_smoothing": smoothing}
    gen.config = gen.config.model_copy(update=update)
    audio = torch.from_numpy(np.ascontiguousarray(windows.audio))
    speaker = torch.zeros(len(audio), dtype=torch.long)
    noise = None
    if noise_std > 0:
        seeded = torch.Generator().manual_seed(0)
        noise = torch.randn(len(audio), gen.config.noise_dim, generator=seeded) * noise_std
    return agent.stats.decode(gen(audio, speaker, noise=noise)[0].numpy())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=None)
    args = parser.parse_args()

    corpus = synthetic.make_corpus(seed=args.seed)
    source = corpus.source
    windows = evaluation_windows(source.test)
    print(f"source {source.name}: {len(windows.poses)} held-out windows; torch threads "
          f"{torch.get_num_threads()}")  # fmt: skip
    median = median_baseline(source.train, source.test)
    print(f"{'median pose':34s} PCK {metrics.pck(median, windows.poses):.3f}")
    print(f"{'truth':34s} BC {metrics.beat_consistency_poses(windows.poses, windows.audio):.3f}")
    for training in ("predicted", "labels"):
        start = time.perf_counter()
        agent = Agent.pretrain(source.train, seed=args.seed, iterations=args.iterations,
                               device="cpu", mixture=training)  # fmt: skip
        agent.model.eval()
        print(f"pretrained with mixture={training!r} in {time.perf_counter() - start:.0f} s")
        variants = (("soft", 0.0, 1), ("hard", 0.0, 1), ("hard", 0.0, 3), ("hard", 0.0, 5),
                    ("hard", 0.0, 9), ("soft", 1.0, 1), ("soft", 2.0, 1))  # fmt: skip
        for mixture, noise, smoothing in variants:
            pred = _generate(agent, windows, mixture, noise, smoothing)
            label = f"  train {training}, generate {mixture}"
            label += f" over {smoothing}" if smoothing > 1 else ""
            label += f", noise {noise}" if noise else ""
            print(f"{label:34s} {_scores(pred, windows, agent.stats)}")


if __name__ == "__main__":
    main()
