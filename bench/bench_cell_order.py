"""How long a benchmark's cells keep its workers busy, in the old start order and in today's.

``personalize benchmark --workers W`` hands its (strategy, seed) cells to W processes in the
order of :func:`personalize.benchmark.protocol.cell_order` (seed by seed, longest first inside
a seed); before the eleventh session they started in the configured strategy order. This
script replays both orders as a pool does (each cell goes to the first worker that is free)
and prints the time until the last cell ends, against the ideal (all work split evenly).
Nothing is trained. The cell durations are the measured ones of :data:`CELL_SECONDS` for every
seed, or with ``--run DIR`` each finished cell's own training seconds::

    python bench/bench_cell_order.py --seeds 3 --workers 2
    python bench/bench_cell_order.py --run runs/synthetic-2min --workers 2
"""

from __future__ import annotations

import argparse
import heapq
import json
from pathlib import Path

from personalize.benchmark.protocol import CELL_SECONDS, DEFAULT_STRATEGIES, cell_order


def makespan(durations: list[float], workers: int) -> float:
    """Seconds until the last of ``durations`` ends when each starts on the first free worker."""
    free_at = [0.0] * workers
    for seconds in durations:
        heapq.heappush(free_at, heapq.heappop(free_at) + seconds)
    return max(free_at)


def cell_seconds(run: Path | None, strategies: list[str], seeds: list[int]) -> dict:
    """(strategy, seed) → training seconds: a run's finished cells, or :data:`CELL_SECONDS`."""
    if run is None:
        return {(s, k): CELL_SECONDS[s] for s in strategies for k in seeds}
    found = {}
    for s in strategies:
        for k in seeds:
            path = run / "cells" / s / f"seed{k}.json"
            if not path.is_file():
                raise SystemExit(f"{path} is missing: that cell is not finished")
            found[s, k] = float(sum(json.loads(path.read_text())["seconds"]))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, default=None, help="a benchmark run folder")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    strategies, seeds = list(DEFAULT_STRATEGIES), list(range(args.seeds))
    seconds = cell_seconds(args.run, strategies, seeds)
    configured = [(s, k) for k in seeds for s in strategies]
    for name, order in (
        ("configured order", configured),
        ("cell_order", cell_order(strategies, seeds)),
    ):
        total = makespan([seconds[key] for key in order], args.workers)
        print(f"{name:>16}: {total:7.0f} s")
    print(f"{'ideal':>16}: {sum(seconds.values()) / args.workers:7.0f} s "
          f"({len(seconds)} cells, {args.workers} workers)")  # fmt: skip


if __name__ == "__main__":
    main()
