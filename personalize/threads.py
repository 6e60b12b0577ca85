"""How many CPU threads torch uses: the one place that decides and sets it (issue 15).

Torch's default is one thread per core, and its OpenMP workers spin while they wait. That is
the fastest setting on an idle machine and the slowest on a busy one: on two cores with two
other busy processes, two spinning threads wait on each other through every time slice the
other processes take. :func:`default_threads` therefore looks at the cores this process may
run on (its CPU affinity) and at how many other tasks are runnable right now, and leaves the
busy cores alone. ``bench/bench_threads.py`` measures the settings idle and under load
(numbers in docs/performance.md).

An explicit count (``--threads``, ``OMP_NUM_THREADS``, or :func:`configure_threads` with a
number) always wins over the heuristic.
"""

from __future__ import annotations

import os
import time

__all__ = ["available_cores", "busy_cores", "configure_threads", "default_threads"]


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


def default_threads() -> int:
    """Threads for torch's intra-op pool: the available cores minus the busy ones, at least 1.

    ``OMP_NUM_THREADS``, when set to a positive integer, is returned as it is.
    """
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) > 0:
        return int(env)
    cores = available_cores()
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
