"""The continual-learning benchmark (SPEC 6, 7).

A source model pretrained on one high-resource speaker learns the target speakers in a fixed
order, from 2 or 10 minutes each, for several seeds (different low-resource subsets) and every
strategy. After every experience, every learned speaker is scored on its held-out data; the
R matrices give Average Final PCK/FID and Average Forgetting.

    from personalize.benchmark import BenchmarkConfig, run_benchmark
    report = run_benchmark(BenchmarkConfig(strategies=["cdiffgan", "replay"]), "bench-out")
"""

from personalize.benchmark.protocol import (
    PUBLISHED,
    BenchmarkConfig,
    BenchmarkData,
    load_benchmark_data,
    run_benchmark,
)
from personalize.benchmark.report import summarize, write_report

__all__ = [
    "PUBLISHED",
    "BenchmarkConfig",
    "BenchmarkData",
    "load_benchmark_data",
    "run_benchmark",
    "summarize",
    "write_report",
]
