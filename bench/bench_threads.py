"""Training-step time under load, for each thread setting (issue 15).

Runs the same learning work (``--steps`` G+D steps of the shared GAN loop on the ``cpu``
preset, batch 32 x 64 frames, after 2 warm-up steps) in a fresh process for every setting:

- ``1`` and ``2``: an explicit ``torch.set_num_threads``;
- ``default``: personalize imported before torch (as the CLI does: passive OpenMP workers),
  then :func:`personalize.threads.configure_threads`;
- ``heuristic``: torch imported first (spinning workers), then ``configure_threads``, which
  then leaves the cores the run queue shows busy alone;
- ``torch``: torch's own default (one thread per core, spinning OpenMP workers);
- ``2p``: two threads with ``OMP_WAIT_POLICY=PASSIVE`` (workers sleep instead of spinning);

first on an idle machine, then beside ``--busy`` processes that each keep a core busy (a
pure-Python loop, as a compile or a browser tab would). Prints the median step time of each
setting and its slowdown against the best setting under the same load.

    OMP_NUM_THREADS= python bench/bench_threads.py [--steps 8] [--busy 2] [--json out.json]

Run it on an otherwise idle machine: other load adds to the "idle" rows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

WORKER = r"""
import json, statistics, sys, time
setting, steps = sys.argv[1], int(sys.argv[2])
if setting == "default":
    import personalize  # first, as the CLI does: OpenMP's passive wait policy
import torch
from personalize.threads import configure_threads
if setting in ("default", "heuristic"):
    threads = configure_threads()
elif setting != "torch":
    threads = configure_threads(int(setting.rstrip("p")))
threads = torch.get_num_threads()
sys.path.insert(0, "bench")
from bench_train_step import build
from personalize import synthetic
exp = synthetic.make_corpus(seed=0).source.train.subset(minutes=2)
loop, bank = build("cpu", exp, "cpu", 32)
times = []
for i in range(steps + 2):
    batch = bank.sample(32, loop.sampler)
    start = time.perf_counter()
    loop.d_step(batch)
    loop.g_step(batch)
    if i >= 2:
        times.append(time.perf_counter() - start)
print(json.dumps({"threads": threads, "median_s": statistics.median(times)}))
"""

BUSY = "while True: pass"


def run_setting(setting: str, steps: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY")}
    if setting.endswith("p"):
        env["OMP_WAIT_POLICY"] = "PASSIVE"
    out = subprocess.run(
        [sys.executable, "-c", WORKER, setting, str(steps)],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--busy", type=int, default=2)
    parser.add_argument("--settings", default="1,2,2p,default,heuristic,torch")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    settings = args.settings.split(",")
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, steps {args.steps}")
    results: dict[str, dict[str, dict]] = {}
    for load in ("idle", f"{args.busy} busy"):
        busy = []
        if load != "idle":
            busy = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(args.busy)]
            time.sleep(2.0)
        try:
            results[load] = {s: run_setting(s, args.steps) for s in settings}
        finally:
            for proc in busy:
                proc.kill()
                proc.wait()
        best = min(r["median_s"] for r in results[load].values())
        print(f"\n{load}:")
        print(f"  {'setting':<8} {'threads':>7} {'step s':>8} {'x best':>7}")
        for s, r in results[load].items():
            print(f"  {s:<8} {r['threads']:>7} {r['median_s']:>8.3f} {r['median_s'] / best:>7.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
