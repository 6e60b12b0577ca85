"""Training-step speed: one G step and one D step of the shared GAN loop, batch 32, 64 frames.

For each preset, builds the model with real pose statistics and k-means mode centers from a
synthetic clip, then times ``GanLoop.g_step`` (L_rec + L_adv + L_mix + λ_id L_id, backward,
clipping, Adam) and ``GanLoop.d_step`` (a no-grad generator pass, D and P losses, backward,
clipping, Adam) on a batch of 32 windows of 64 pose frames (427 audio frames). Reports the
median over ``--runs`` steps after ``--warmup`` steps and the parameter counts of G, D and P.

    python bench/bench_train_step.py                      # cpu and paper presets
    python bench/bench_train_step.py --presets cpu --runs 20 --json out.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from personalize import synthetic
from personalize.batching import WindowBank
from personalize.data.experience import Experience
from personalize.data.poses import PoseStats
from personalize.model import GestureModel, fit_modes, preset_config
from personalize.training import GanLoop, LoopConfig


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def build(preset: str, exp: Experience, device: str, batch: int) -> tuple[GanLoop, WindowBank]:
    """A loop on a model of ``preset`` with statistics and modes fitted to ``exp``."""
    torch.manual_seed(0)
    windows = exp.windows()
    stats = PoseStats.fit(windows.poses)
    model = GestureModel(preset_config(preset))
    centers = fit_modes(stats.encode(windows.poses), model.config.num_modes, seed=0)
    model.mode_centers.copy_(torch.from_numpy(centers))
    model.to(device)
    bank = WindowBank(windows, stats, 0, centers, device=device)
    loop = GanLoop(
        model, LoopConfig(batch_size=batch), lambda loop: bank.sample(batch, loop.sampler)
    )
    return loop, bank


def median_step(step, make_batch, runs: int, warmup: int, device: str) -> float:
    times = []
    for i in range(warmup + runs):
        batch = make_batch()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        step(batch)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if i >= warmup:
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="cpu,paper", help="comma-separated presets")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--runs", type=int, default=10, help="timed steps of each kind")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps of each kind")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--json", type=Path, help="also write the results as JSON here")
    args = parser.parse_args(argv)

    style = synthetic.make_style("bench", seed=0)
    clip = synthetic.synthesize_clip(style, 60.0, seed=0, name="bench").to_clip()
    exp = Experience("bench", (clip,), source="bench")
    print(
        f"# batch {args.batch_size} x 64 frames, device {args.device}, torch {torch.__version__},"
        f" {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}"
    )
    results = []
    for preset in [p.strip() for p in args.presets.split(",") if p.strip()]:
        loop, bank = build(preset, exp, args.device, args.batch_size)
        loop.model.train()

        def draw(loop=loop, bank=bank):
            return bank.sample(args.batch_size, loop.sampler)

        g = median_step(loop.g_step, draw, args.runs, args.warmup, args.device)
        d = median_step(loop.d_step, draw, args.runs, args.warmup, args.device)
        model = loop.model
        row = {
            "preset": preset,
            "batch_size": args.batch_size,
            "g_step_seconds": g,
            "d_step_seconds": d,
            "iteration_seconds_mean": 0.5 * (g + d),
            "generator_parameters": count(model.generator),
            "discriminator_parameters": count(model.discriminator),
            "style_encoder_parameters": count(model.style_encoder),
            "runs": args.runs,
            "device": args.device,
            "threads": torch.get_num_threads(),
        }
        assert all(np.isfinite([g, d]))
        results.append(row)
        print(
            f"{preset:>6}: G step {g:.3f} s, D step {d:.3f} s (median of {args.runs}); "
            f"params G {row['generator_parameters']:,}, D {row['discriminator_parameters']:,}, "
            f"P {row['style_encoder_parameters']:,}"
        )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
