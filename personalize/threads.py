"""How many CPU threads torch uses: the one place that decides and sets it (issue 15).

Torch's default is one thread per core, and its OpenMP workers spin while they wait. That is
the fastest setting on an idle machine and the slowest on a busy one: on two cores with two
other busy processes, two spinning threads wait on each other through every time slice the
other processes take (10x slower than the best setting, measured by
``bench/bench_threads.py``; numbers in docs/performance.md). Two things avoid it:

- importing :mod:`personalize` before torch sets ``OMP_WAIT_POLICY=PASSIVE`` (unless the user
  set a policy), so waiting workers sleep; then every available core is used
  (the best setting idle and beside two busy processes);
- where torch was loaded first (so the workers spin), :func:`default_threads` leaves the cores
  that the run queue shows busy alone.

An explicit count (``--threads``, ``OMP_NUM_THREADS``, or :func:`configure_threads` with a
number) always wins over the heuristic.
"""

from __future__ import annotations

import os
import time

__all__ = [
    "available_cores",
    "busy_cores",
    "configure_threads",
    "default_threads",
    "passive_workers",
]


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity; ``os.cpu_count()`` where unknown)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _runnable_now() -> int | None:
    """Tasks runnable on the whole machine at this instant (Linux ``/proc/loadavg``)."""
    try:
        with open("/proc/loadavg", encoding="ascii") as f:
            running = f.read().split()[3].split("/")[0]
        return int(running)
    except (OSError, IndexError, ValueError):
        return None


def busy_cores(samples: int = 5, interval: float = 0.02) -> float:
    """How many cores other processes keep busy now, estimated from the run queue.

    The median of ``samples`` readings of the runnable-task count, ``interval`` seconds apart,
    minus this process's own thread; the one-minute load average where the run queue cannot be
    read. The run queue is instantaneous, so it sees load that started seconds ago, which the
    load average only shows after a minute.
    """
    readings = []
    for i in range(samples):
        value = _runnable_now()
        if value is None:
            break
        readings.append(value)
        if i + 1 < samples:
            time.sleep(interval)
    if readings:
        readings.sort()
        return max(0.0, float(readings[len(readings) // 2]) - 1.0)
    try:
        return max(0.0, os.getloadavg()[0] - 1.0)
    except (AttributeError, OSError):
        return 0.0


def passive_workers() -> bool:
    """Whether torch's OpenMP workers sleep while waiting (the policy was passive when torch
    loaded, as :mod:`personalize` arranges when it is imported first)."""
    import personalize

    return bool(getattr(personalize, "_OMP_PASSIVE", False))


def default_threads() -> int:
    """Threads for torch's intra-op pool.

    ``OMP_NUM_THREADS``, when set to a positive integer, is returned as it is. With passive
    OpenMP workers (:func:`passive_workers`), every available core; with spinning ones, the
    available cores minus those other processes keep busy, at least 1.
    """
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) > 0:
        return int(env)
    cores = available_cores()
    if passive_workers():
        return cores
    free = cores - busy_cores()
    return int(max(1, min(cores, round(free))))


def configure_threads(threads: int | None = None) -> int:
    """Set torch's intra-op thread count and return it.

    Args:
        threads: an explicit count, or None for :func:`default_threads`.

    Raises:
        ConfigError: ``threads`` below 1.
    """
    from personalize.errors import ConfigError

    if threads is not None and (isinstance(threads, bool) or int(threads) < 1):
        raise ConfigError(f"threads must be at least 1, got {threads}")
    count = default_threads() if threads is None else int(threads)
    import torch

    if torch.get_num_threads() != count:
        torch.set_num_threads(count)
    return count
