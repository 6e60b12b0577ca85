"""Score a finished benchmark run again after motion matching, without training anything.

``personalize benchmark --match-motion L`` trains every cell as the published protocol does and
scores the poses after motion matching (:mod:`personalize.matching`). The training does not
depend on the matching, and a run saves the held-out poses it scored after every experience
(``cells/<strategy>/seed<k>/poses_exp<i>.npz``). So the matched scores of an *unmatched* run's
cells follow from its saved poses alone: each learned speaker's windows are matched against the
speaker's own training subset of the cell's seed and scored as the benchmark scores them
(:func:`personalize.evaluation.score_windows`). The result is the run ``--match-motion`` would
have made (tested against one, ``tests/test_benchmark.py``), in minutes instead of the hours
of training, so that matching settings can be compared on the same cells.

``OUT`` gets a complete run folder: ``config.json`` with the matching settings, each cell's
record with its R matrices rescored, the baselines copied with the matched source added
(``source_matched``, as a matched run has it) and ``report.md``. Read it with
``bench/bench_targets.py OUT`` like any run.

    python bench/bench_rematch.py RUN OUT [--segment 10] [--audio-weight 0.5] \\
        [--strategies adapter,cdiffgan]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from personalize.agent import Agent
from personalize.benchmark.protocol import BenchmarkConfig, add_source_matched, load_benchmark_data
from personalize.benchmark.report import write_report
from personalize.continual import R_METRICS, r_matrices
from personalize.data.experience import WINDOW
from personalize.data.poses import NUM_JOINTS
from personalize.evaluation import evaluation_windows, score_windows
from personalize.matching import DEFAULT_AUDIO_WEIGHT, DEFAULT_SEGMENT, MotionLibrary, match_motion


def run_data(config: BenchmarkConfig):
    """The run's data: the benchmark's own, or the check corpus of ``bench/check_corpus.py``
    (whose runs record ``data`` as ``check:pats-stats:v<N>``)."""
    if config.data is not None and config.data.startswith("check:"):
        from check_corpus import CHECK_VERSION, check_benchmark_data, make_check_corpus

        if config.data != f"check:pats-stats:v{CHECK_VERSION}":
            raise SystemExit(f"the run used {config.data}; this checkout builds v{CHECK_VERSION}")
        return check_benchmark_data(make_check_corpus(config.corpus_seed))
    return load_benchmark_data(config)


def rematch_cell(cell_dir: Path, cell: dict, data, config: BenchmarkConfig, stats) -> dict:
    """The cell's record with every R entry scored after matching its saved poses."""
    tasks = {name: (train, test) for name, train, test in data.targets}
    libraries, windows = {}, {}
    for name in cell["speakers"]:
        train, test = tasks[name]
        subset = train.subset(minutes=config.minutes, seed=cell["seed"])
        libraries[name] = MotionLibrary.from_experience(
            subset, config.match_motion, config.match_audio_weight
        )
        windows[name] = evaluation_windows(test)
    m = len(cell["speakers"])
    rows = []
    for i in range(len(cell["seconds"])):
        row = {k: [float("nan")] * m for k in R_METRICS}
        with np.load(cell_dir / f"poses_exp{i}.npz") as saved:
            for j, name in enumerate(cell["speakers"][: i + 1]):
                win = windows[name]
                pred = saved[name].reshape(len(win.poses), WINDOW, NUM_JOINTS, 2)
                matched = match_motion(pred, libraries[name], audio=win.audio)
                scores = score_windows(matched, win, stats)
                for k in R_METRICS:
                    row[k][j] = float(scores[k])
        rows.append(row)
    return {**cell, "R": {k: r.tolist() for k, r in r_matrices(rows, m).items()}}


def rematch_run(
    run: Path,
    out: Path,
    segment: int = DEFAULT_SEGMENT,
    audio_weight: float = DEFAULT_AUDIO_WEIGHT,
    strategies: list[str] | None = None,
) -> dict:
    """Write ``out``: the finished cells of ``run`` scored after motion matching.

    Raises:
        SystemExit: ``run`` is itself matched, or holds no finished cell of ``strategies``.
    """
    saved = json.loads((run / "config.json").read_text())
    if saved.get("match_motion") is not None:
        raise SystemExit(f"{run} is scored after matching already; give an unmatched run")
    config = BenchmarkConfig(
        **{**saved, "match_motion": segment, "match_audio_weight": audio_weight}
    )
    if strategies:
        config = config.model_copy(update={"strategies": strategies})
    data = run_data(config)
    source = Agent.load(run / "source", device="cpu")
    stats = source.stats
    cells = []
    for strategy in config.strategies:
        for seed in config.seeds:
            record = run / "cells" / strategy / f"seed{seed}.json"
            if record.is_file():
                cell = json.loads(record.read_text())
                cells.append(rematch_cell(record.with_suffix(""), cell, data, config, stats))
                print(f"rescored {strategy} seed {seed}", flush=True)
    if not cells:
        raise SystemExit(f"{run} holds no finished cell of {', '.join(config.strategies)}")
    out.mkdir(parents=True, exist_ok=True)
    seeds = sorted({c["seed"] for c in cells})
    current = config.model_copy(update={"seeds": seeds}).model_dump(mode="json")
    (out / "config.json").write_text(json.dumps(current, indent=2, sort_keys=True))
    for cell in cells:
        path = out / "cells" / cell["strategy"] / f"seed{cell['seed']}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(cell))
    baselines = []
    for seed in seeds:
        path = run / "baselines" / f"seed{seed}.json"
        if path.is_file():  # the run's baselines, and the source matched as the cells are
            record = add_source_matched(json.loads(path.read_text()), config, data, source, seed)
            (out / "baselines").mkdir(exist_ok=True)
            (out / "baselines" / path.name).write_text(json.dumps(record, indent=2))
            baselines.append(record)
    total = float(sum(sum(c["seconds"]) for c in cells))  # the training the cells took
    result = {"config": current, "cells": cells, "seconds": total, "baselines": baselines}
    write_report(result, out, data)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a finished, unmatched benchmark run")
    parser.add_argument("out", type=Path, help="folder for the rescored run")
    parser.add_argument("--segment", type=int, default=DEFAULT_SEGMENT)
    parser.add_argument("--audio-weight", type=float, default=DEFAULT_AUDIO_WEIGHT)
    parser.add_argument("--strategies", help="comma-separated (default: the run's)")
    args = parser.parse_args()
    chosen = args.strategies.split(",") if args.strategies else None
    rematch_run(args.run, args.out, args.segment, args.audio_weight, chosen)
    print(f"wrote {args.out / 'report.md'}")


if __name__ == "__main__":
    main()
