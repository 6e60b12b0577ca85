"""Streaming latency: the lookahead of :class:`~personalize.streaming.GestureStream` and its
compute per audio chunk on one core.

Builds an agent of ``--preset`` (weights untrained: speed does not depend on their values),
synthesizes ``--seconds`` of speech, and pushes it through a stream in ``--chunk-ms`` chunks
(resampled first to ``--rate`` when it is not 16 kHz, so that the stream's resampler runs
too). Reports the algorithmic latency (lookahead: audio past a frame's end that must arrive
before the frame is out) and the wall time of each push (features + generator + cross-fade):
median, p95, max, and the share of real time it takes.

    OMP_NUM_THREADS=1 python bench/bench_streaming.py                # cpu preset, live, 16 kHz
    OMP_NUM_THREADS=1 python bench/bench_streaming.py --rate 48000 --latency offline

Goal (issue 13): lookahead <= 100 ms and <= 20 ms of compute per 100 ms chunk, ``cpu`` preset,
one core.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from personalize import Agent, synthetic
from personalize.data.audio import SAMPLE_RATE
from personalize.data.poses import PoseStats
from personalize.model import GestureModel, preset_config
from personalize.registry import Registry, SpeakerRecord
from personalize.streaming import GestureStream


def build_agent(preset: str, poses: np.ndarray) -> Agent:
    torch.manual_seed(0)
    model = GestureModel(preset_config(preset)).eval()
    registry = Registry()
    registry.add(SpeakerRecord(name="bench", row=0, strategy="pretrain"))
    return Agent(model, PoseStats.fit(poses), registry)


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def run(agent: Agent, wave: np.ndarray, rate: int, chunk_ms: float, latency: str) -> dict:
    """Stream ``wave`` in chunks; ``latency`` is a preset name or ``HOP:FADE``."""
    if ":" in latency:
        hop, fade = (int(v) for v in latency.split(":"))
        settings = {"hop": hop, "fade": fade}
    else:
        settings = {"latency": latency}
    stream = GestureStream.from_agent(agent, "bench", sample_rate=rate, **settings)
    chunk = max(1, round(rate * chunk_ms / 1000))
    times, windows = [], []
    frames = 0
    for i in range(0, len(wave), chunk):
        before = stream.windows_run
        start = time.perf_counter()
        frames += len(stream.push(wave[i : i + chunk]))
        times.append((time.perf_counter() - start) * 1000)
        windows.append(stream.windows_run - before)
    frames += len(stream.close())
    steady = times[len(times) // 10 :]  # skip warm-up (first allocations, first windows)
    return {
        "latency": latency,
        "rate": rate,
        "chunk_ms": chunk_ms,
        "lookahead_ms": round(stream.lookahead_s * 1000, 1),
        "chunks": len(times),
        "frames": frames,
        "windows_per_chunk": round(statistics.mean(windows), 2),
        "compute_ms_median": round(statistics.median(steady), 2),
        "compute_ms_p95": round(percentile(steady, 95), 2),
        "compute_ms_max": round(max(steady), 2),
        "real_time_share": round(statistics.mean(steady) / chunk_ms, 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--seconds", type=float, default=30.0, help="audio length (default 30)")
    parser.add_argument("--chunk-ms", type=float, default=100.0)
    parser.add_argument("--rate", default="16000,48000", help="comma-separated sample rates")
    parser.add_argument(
        "--latency", default="live,2:4,offline", help="comma-separated presets or HOP:FADE"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--json", type=Path, help="also write the results as JSON here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    import librosa

    style = synthetic.make_style("bench", seed=0)
    clip = synthetic.synthesize_clip(style, args.seconds, seed=0, name="bench", features=False)
    agent = build_agent(args.preset, clip.poses)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"# {args.seconds:.0f} s of speech, preset {args.preset}, {args.chunk_ms:g} ms chunks, "
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), "
        f"{os.cpu_count()} cores, load {load:.1f}, {platform.processor() or platform.machine()}"
    )
    print(
        f"{'latency':>8} {'rate':>6} {'lookahead':>10} {'win/chunk':>9} {'median':>8} "
        f"{'p95':>8} {'max':>8} {'of real time':>12}"
    )
    results = []
    for rate in [int(r) for r in args.rate.split(",")]:
        wave = clip.wave
        if rate != SAMPLE_RATE:
            wave = librosa.resample(wave, orig_sr=SAMPLE_RATE, target_sr=rate)
        wave = wave.astype(np.float32)
        for latency in [s.strip() for s in args.latency.split(",") if s.strip()]:
            r = run(agent, wave, rate, args.chunk_ms, latency)
            results.append(r)
            print(
                f"{latency:>8} {rate:>6} {r['lookahead_ms']:>8.1f}ms {r['windows_per_chunk']:>9} "
                f"{r['compute_ms_median']:>6.2f}ms {r['compute_ms_p95']:>6.2f}ms "
                f"{r['compute_ms_max']:>6.2f}ms {100 * r['real_time_share']:>11.1f}%"
            )
    if args.json:
        args.json.write_text(json.dumps({"load": load, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
