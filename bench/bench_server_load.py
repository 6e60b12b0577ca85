"""Load test of ``personalize serve`` on loopback: N clients stream speech in real time.

Starts the server in a child process on a free 127.0.0.1 port (an untrained ``--preset``
agent: speed does not depend on the weights), then runs ``--clients``
WebSocket clients at once. Each streams ``--seconds`` of synthetic speech in 100 ms messages
paced in real time, as a microphone would, then ends its stream. Reports the pose frames per
second the server delivered, the latency of each frame (arrival minus the moment its audio
ended, i.e. lookahead + chunking + queueing + compute) as percentiles, and the errors
(error messages, dropped connections, missing frames). Bounded: every client stops after
``--seconds`` plus a grace period, and the whole run after a hard deadline.

    OMP_NUM_THREADS=1 python bench/bench_server_load.py --clients 20 --seconds 30
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import multiprocessing as mp
import os
import socket
import statistics
import time
from pathlib import Path

import numpy as np

CHUNK_S = 0.1


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(port: int, preset: str, max_streams: int, threads: int) -> None:
    import torch
    import uvicorn

    torch.set_num_threads(threads)
    from bench_streaming import build_agent

    from personalize import synthetic
    from personalize.server import Limits, create_app

    style = synthetic.make_style("bench", seed=0)
    clip = synthetic.synthesize_clip(style, 10.0, seed=0, features=False)
    agent = build_agent(preset, clip.poses)
    app = create_app(agent, limits=Limits(max_streams=max_streams))
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="error")


async def _client(url: str, speaker: str, wave: np.ndarray, rate: int, deadline: float) -> dict:
    import websockets

    chunk = round(CHUNK_S * rate)
    latencies: list[float] = []
    result = {"frames": 0, "errors": [], "latencies": latencies}
    try:
        async with websockets.connect(url, max_size=1 << 22) as ws:
            await ws.send(json.dumps({"type": "start", "speaker": speaker, "sample_rate": rate}))
            ready = json.loads(await ws.recv())
            if ready.get("type") != "ready":
                result["errors"].append(ready.get("code", "no ready"))
                return result
            t0 = time.perf_counter()

            async def send() -> None:
                for i in range(0, len(wave), chunk):
                    due = t0 + min(len(wave), i + chunk) / rate
                    await asyncio.sleep(max(0.0, due - time.perf_counter()))
                    await ws.send(wave[i : i + chunk].astype("<f4").tobytes())
                await ws.send(json.dumps({"type": "end"}))

            sender = asyncio.create_task(send())
            while True:
                left = deadline - time.perf_counter()
                msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=max(0.1, left)))
                now = time.perf_counter()
                if msg["type"] == "frames":
                    n = len(msg["poses"])
                    for f in range(msg["start"], msg["start"] + n):
                        spoken = t0 + min((f + 1) / 15, len(wave) / rate)
                        latencies.append((now - spoken) * 1000)
                    result["frames"] += n
                elif msg["type"] == "done":
                    break
                elif msg["type"] == "error":
                    result["errors"].append(msg["code"])
            await sender
    except Exception as exc:  # noqa: BLE001 - every failure is a counted error
        result["errors"].append(type(exc).__name__)
    return result


async def _run(url: str, clients: int, wave: np.ndarray, rate: int, seconds: float) -> list:
    deadline = time.perf_counter() + seconds + 30.0
    speaker = "bench"
    return await asyncio.gather(
        *(_client(url, speaker, wave, rate, deadline) for _ in range(clients))
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--rate", type=int, default=16_000)
    parser.add_argument("--threads", type=int, default=1, help="torch threads in the server")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    import librosa

    from personalize import synthetic

    style = synthetic.make_style("load", seed=1)
    clip = synthetic.synthesize_clip(style, max(args.seconds, 5.0), seed=1, features=False)
    wave = clip.wave[: int(args.seconds * 16_000)]
    if args.rate != 16_000:
        wave = librosa.resample(wave, orig_sr=16_000, target_sr=args.rate)
    wave = wave.astype(np.float32)

    port = _free_port()
    ctx = mp.get_context("spawn")
    server = ctx.Process(
        target=_serve, args=(port, args.preset, args.clients, args.threads), daemon=True
    )
    server.start()
    try:
        start = time.monotonic()
        while True:  # wait for the port
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                if time.monotonic() - start > 120 or not server.is_alive():
                    raise SystemExit("the server did not start") from None
                time.sleep(0.2)
        began = time.perf_counter()
        url = f"ws://127.0.0.1:{port}/ws/stream"
        results = asyncio.run(_run(url, args.clients, wave, args.rate, args.seconds))
        wall = time.perf_counter() - began
    finally:
        server.terminate()
        server.join(10)
    from personalize.inference import pose_frames_for

    samples_16k = math.ceil(len(wave) * 16_000 / args.rate)
    expected = pose_frames_for(1 + (samples_16k - 512) // 160)
    lat = [x for r in results for x in r["latencies"]]
    frames = sum(r["frames"] for r in results)
    errors = [e for r in results for e in r["errors"]]
    missing = sum(max(0, expected - r["frames"]) for r in results)
    load = os.getloadavg()[0]
    summary = {
        "clients": args.clients,
        "seconds": args.seconds,
        "wall_s": round(wall, 1),
        "frames": frames,
        "frames_per_s": round(frames / wall, 1),
        "frames_per_s_needed": 15 * args.clients,
        "latency_ms": {
            q: round(float(np.percentile(lat, p)), 1) if lat else None
            for q, p in (("p50", 50), ("p90", 90), ("p99", 99), ("max", 100))
        },
        "latency_ms_mean": round(statistics.mean(lat), 1) if lat else None,
        "errors": len(errors),
        "error_kinds": sorted(set(errors)),
        "missing_frames": missing,
        "load_after": round(load, 1),
        "cores": os.cpu_count(),
    }
    print(json.dumps(summary, indent=2))
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0 if not errors else 1


if __name__ == "__main__":
    raise SystemExit(main())
