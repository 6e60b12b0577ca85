"""Running the benchmark protocol: cells of (strategy, seed), resumable (SPEC 7).

Output folder layout::

    OUT/
      config.json                         # the BenchmarkConfig (a resumed run must match it)
      source/                             # the pretrained source agent (built once)
      cells/<strategy>/seed<k>/
        agent/                            # the agent while the cell runs (removed when done)
        steps.json                        # one entry per finished experience: R rows, times
        poses_exp<i>.npz                  # generated held-out poses after experience i
      cells/<strategy>/seed<k>.json       # the finished cell
      baselines/seed<k>.json              # median/retrieval/source scores of each target
      report.json, report.md, plots/      # written by personalize.benchmark.report

A killed run resumes from its finished cells and, inside a cell, from its last finished
experience (the cell's agent directory commits every experience atomically).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from personalize.continual import R_METRICS, Task, continual_run, r_matrices
from personalize.data.experience import WINDOW, Experience
from personalize.errors import ConfigError, DataError
from personalize.threads import available_cores

METRICS = R_METRICS
"""Metrics recorded in R matrices (:data:`personalize.continual.R_METRICS`; cells recorded
before issue 11 hold only the first four)."""

BASELINE_FORMAT = 1
"""Version of the ``baselines/seed<k>.json`` records; a file of another version is redone."""

PATS_ORDER = ("oliver", "maher", "chemistry", "ytch_prof", "lec_evol")
"""The published order on PATS: the source speaker, then the four new speakers."""

PUBLISHED: dict[str, dict[str, float]] = {
    # SPEC 7 / thesis Table 6.1, 2 minutes per speaker, PATS.
    "diffgan": {"fid": 350.3, "pck": 0.20, "forget_fid": 343.3, "forget_pck": 0.16},
    "mergan-jtr": {"fid": 171.9, "pck": 0.17, "forget_fid": 158.6, "forget_pck": 0.08},
    "mergan-ra": {"fid": 309.1, "pck": 0.25, "forget_fid": 271.8, "forget_pck": 0.10},
    "cdiffgan": {"fid": 114.9, "pck": 0.35, "forget_fid": 16.2, "forget_pck": 0.00},
    "replay": {"fid": 90.5, "pck": 0.35, "forget_fid": 0.6, "forget_pck": 0.01},
    "joint": {"fid": 22.0, "pck": 0.40, "forget_fid": 5.6, "forget_pck": 0.01},
}
"""Published Average Final FID/PCK and Average Forgetting FID/PCK at 2 minutes."""

DEFAULT_STRATEGIES = (
    "finetune", "minegan", "replay", "mergan-jtr", "mergan-ra", "diffgan", "cdiffgan", "joint",
    "adapter",
)  # fmt: skip
"""The eight SPEC 5 strategies and the per-speaker adapters of issue 7."""


CELL_SECONDS: dict[str, float] = {
    "mergan-ra": 711, "joint": 450, "finetune": 419, "mergan-jtr": 395, "replay": 388,
    "diffgan": 338, "minegan": 300, "cdiffgan": 234, "adapter": 85,
}  # fmt: skip
"""Measured seconds of one default cell of four 2-minute speakers (one thread, another cell
beside it; docs/performance.md, tenth session). Only the order in which cells start uses it
(:func:`cell_order`): what a cell computes does not depend on it."""


def cell_order(strategies: list[str], seeds: list[int]) -> list[tuple[str, int]]:
    """The order in which a run starts its (strategy, seed) cells.

    Seed-major, so that an interrupted run has whole seeds of every strategy to report. Inside
    a seed, the longest cells start first (:data:`CELL_SECONDS`; a strategy without a
    measurement, e.g. a plugin, counts as the longest): with several workers, the last cells
    to start are then the short ones, and no worker waits long for the last one to finish
    (longest-processing-time-first scheduling). Ties keep the configured order.
    """
    longest = max(CELL_SECONDS.values()) + 1.0
    by_cost = sorted(strategies, key=lambda s: -CELL_SECONDS.get(s, longest))
    return [(strategy, seed) for seed in seeds for strategy in by_cost]


class BenchmarkConfig(BaseModel):
    """What a benchmark run does."""

    model_config = ConfigDict(extra="forbid")

    strategies: list[str] = Field(default_factory=lambda: list(DEFAULT_STRATEGIES))
    minutes: float = 2.0
    """Minutes of data per new speaker (2 or 10 in the published protocol)."""
    seeds: list[int] = Field(default_factory=lambda: [0, 1, 2])
    """Seeds of the low-resource subsets (and of each strategy's training)."""
    iterations: int | None = None
    """Iterations per experience for every strategy (None: each strategy's default)."""
    pretrain_iterations: int | None = None
    """Source-model iterations (None: the preset's default)."""
    preset: str = "cpu"
    data: str | None = None
    """A PATS root or a speaker-folder data dir; None uses the synthetic corpus."""
    corpus_seed: int = 0
    corpus_sizes: dict[str, float] = Field(default_factory=dict)
    """Overrides of the synthetic corpus sizes (``source_minutes``, ``target_minutes``, ...)."""
    source: str | None = None
    """Source speaker (default: the corpus's source, or oliver on PATS)."""
    targets: list[str] | None = None
    """New speakers in order (default: the corpus's four targets, or the PATS order)."""
    holdout: float = Field(0.0, ge=0.0, lt=1.0)
    """Fraction of each subset that ``learn_speaker`` keeps out of training for its report
    (0: train on the whole subset; the R matrices always use the speakers' test splits).
    Runs made before this setting existed used 0.2."""
    strategy_settings: dict[str, dict] = Field(default_factory=dict)
    """Per-strategy settings, e.g. ``{"replay": {"capacity": 56}}``."""
    match_motion: int | None = Field(None, ge=2)
    """Score every speaker after motion matching with segments of this many frames against
    its own training subset (:mod:`personalize.matching`; None: the generator's own poses,
    the published protocol). Training is unchanged, but the scored poses are then made of
    each speaker's recorded 2 minutes: a strategy that keeps no data is no longer data-free
    at generation."""
    match_audio_weight: float | None = Field(None, ge=0.0)
    """Weight of the speech term of the matching cost (:mod:`personalize.matching`; 0: poses
    only). Set only with ``match_motion``, which fills in the library's default
    (:data:`personalize.matching.DEFAULT_AUDIO_WEIGHT`) so that config.json records the value
    used. Runs saved before the setting existed matched on poses alone (0)."""

    @model_validator(mode="after")
    def _audio_weight_with_matching(self) -> BenchmarkConfig:
        from personalize.matching import DEFAULT_AUDIO_WEIGHT

        if self.match_motion is None and self.match_audio_weight is not None:
            raise ValueError("match_audio_weight is a setting of motion matching: set match_motion")
        if self.match_motion is not None and self.match_audio_weight is None:
            self.match_audio_weight = DEFAULT_AUDIO_WEIGHT
        return self


@dataclass
class BenchmarkData:
    """The source speaker's train/test data and the targets' (train, test) in order."""

    source_train: Experience
    source_test: Experience | None
    targets: list[tuple[str, Experience, Experience]]


def load_benchmark_data(config: BenchmarkConfig) -> BenchmarkData:
    """Load the synthetic corpus (default) or a PATS / speaker-folder root."""
    if config.data is None:
        from personalize import synthetic

        corpus = synthetic.make_corpus(seed=config.corpus_seed, **config.corpus_sizes)
        by_name = {s.name: s for s in corpus.speakers}
        source = by_name[config.source or corpus.source.name]
        names = config.targets or [t.name for t in corpus.targets]
        unknown = [n for n in names if n not in by_name]
        if unknown:
            raise ConfigError(f"unknown target speakers {unknown}; corpus has {sorted(by_name)}")
        return BenchmarkData(
            source.train, source.test, [(n, by_name[n].train, by_name[n].test) for n in names]
        )
    from personalize.data.speaker_dir import load_speaker

    root = Path(config.data)
    is_pats = (root / "processed").is_dir()
    source = config.source or (PATS_ORDER[0] if is_pats else None)
    names = config.targets or (list(PATS_ORDER[1:]) if is_pats else None)
    if source is None or not names:
        raise ConfigError("a speaker-folder data dir needs --source and --targets")

    def split(name: str, which: str) -> Experience:
        return load_speaker(root, name, which)

    return BenchmarkData(
        split(source, "train"),
        split(source, "test"),
        [(n, split(n, "train"), split(n, "test")) for n in names],
    )


def _read_json(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def _write_json(path: Path, value) -> None:
    from personalize.storage import atomic_write

    atomic_write(path, json.dumps(value, indent=2, sort_keys=True).encode())


def source_key(config: BenchmarkConfig):
    """The :class:`~personalize.source_cache.SourceKey` of a run's source model."""
    from personalize import synthetic
    from personalize.source_cache import SourceKey

    synthetic_data = config.data is None
    return SourceKey(
        corpus={"seed": config.corpus_seed, **config.corpus_sizes} if synthetic_data else {},
        generator_version=synthetic.GENERATOR_VERSION if synthetic_data else None,
        data=config.data,
        speaker=config.source,
        preset=config.preset,
        iterations=config.pretrain_iterations,
        seed=config.corpus_seed,
        keep_inputs_minutes=0,  # the published protocol: nothing of the source is kept
    )


def _source_agent(config: BenchmarkConfig, data: BenchmarkData, out: Path, progress: bool):
    """The run's source agent in ``out/source``, pretrained once (:mod:`personalize.source_cache`).

    Raises:
        ConfigError: if ``out/source`` holds a source model made with other settings (e.g.
            by an older corpus generator): its cells would not be this configuration's.
    """
    from personalize.agent import Agent
    from personalize.source_cache import cached_source, refuse_other_source

    path = out / "source"
    key = source_key(config)
    refuse_other_source(
        path, key, what="a source model", fix="another corpus generator? use a new --out"
    )

    def pretrain() -> Agent:
        return Agent.pretrain(
            data.source_train,
            preset=config.preset,
            iterations=config.pretrain_iterations,
            seed=config.corpus_seed,
            validation=data.source_test,
            progress="pretraining the source model" if progress else False,
            keep_inputs_minutes=key.keep_inputs_minutes,
        )

    # Runs made before the key was recorded have none: config.json already says what it is.
    agent, _ = cached_source(path, key, pretrain, device="cpu", unkeyed=True)
    return agent


def _baselines(config: BenchmarkConfig, data: BenchmarkData, out: Path, seed: int) -> dict:
    """The baselines of every target for one seed's training subsets, computed once.

    Per target: ``median`` and ``retrieval`` from the seed's subset (the data every strategy
    learns that speaker from), ``source`` (the pretrained source model with the source
    speaker's style row, what the agent generates before learning the speaker) and ``truth``
    (motion scores of the real poses), all on the target's test split
    (:func:`personalize.baselines.baseline_scores`). A run scored after motion matching adds
    ``source_matched`` (:func:`matched_source_scores`). Stored in ``baselines/seed<k>.json``.
    """
    from personalize.agent import Agent
    from personalize.baselines import baseline_scores

    path = out / "baselines" / f"seed{seed}.json"
    saved = _read_json(path)
    matching = _matching(config)
    if saved is not None and saved.get("format") == BASELINE_FORMAT:
        if matching is None or saved.get("matching") == matching:
            return saved
        record = saved  # e.g. copied from an unmatched run: add the matched source to it
    else:
        record = None
    source = Agent.load(out / "source", device="cpu")
    if record is None:
        scores = {}
        for name, train, test in data.targets:
            subset = train.subset(minutes=config.minutes, seed=seed)
            scores[name] = baseline_scores(subset, test, source.stats, source=source)
        record = {"format": BASELINE_FORMAT, "seed": seed, "minutes": config.minutes,
                  "speakers": [n for n, _, _ in data.targets], "scores": scores}  # fmt: skip
    if matching is not None:
        add_source_matched(record, config, data, source, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_json(path, record)
    return record


def _matching(config: BenchmarkConfig) -> dict | None:
    """The matching settings a run's ``source_matched`` baseline was made with (None: off)."""
    if config.match_motion is None:
        return None
    return {"segment": config.match_motion, "audio_weight": config.match_audio_weight}


def add_source_matched(
    record: dict, config: BenchmarkConfig, data: BenchmarkData, source, seed: int
) -> dict:
    """Add the ``source_matched`` baseline of every target to a seed's baseline ``record``
    (:func:`matched_source_scores` on the seed's subset) and the matching settings it was
    made with; returns ``record``, changed in place."""
    for name, train, test in data.targets:
        subset = train.subset(minutes=config.minutes, seed=seed)
        record["scores"][name]["source_matched"] = matched_source_scores(
            config, source, subset, test
        )
    record["matching"] = _matching(config)
    return record


def matched_source_scores(
    config: BenchmarkConfig, source, train: Experience, test: Experience
) -> dict[str, float]:
    """The ``source_matched`` baseline: the unadapted source model, scored after the run's
    motion matching against the speaker's training subset ``train``.

    Matching makes every pose of the speaker's own recordings, whatever the generator knows
    of the speaker, so matched scores stand beside this row: what matching gives with nothing
    learned (``docs/results.md``, "Motion matching with speech in the cost").
    """
    from personalize.evaluation import evaluate_model
    from personalize.matching import MotionLibrary

    library = MotionLibrary.from_experience(train, config.match_motion, config.match_audio_weight)
    model, row = source.source_model(test.speaker)
    return evaluate_model(model, source.stats, test, row, motion_library=library)


@contextlib.contextmanager
def cell_lines(
    strategy: str,
    seed: int,
    position: tuple[int, int],
    *,
    clock: Callable[[], float] = time.monotonic,
    write: Callable[[str], None] | None = None,
) -> Iterator[None]:
    """Plain lines on stderr as a cell starts and finishes, with its elapsed time.

    So that a benchmark logged to a file says what it is doing between its loops' own
    progress lines (:class:`personalize.progress.ProgressBar`), e.g. while a cell scores its
    speakers. ``position`` is ``(k, n)``: the k-th of n cells (1-based). Nothing is written
    when the cell fails (its error says why).
    """
    from personalize.progress import duration, say

    write = write or say
    name = f"benchmark: cell {strategy} seed {seed} ({position[0]}/{position[1]})"
    write(f"{name} started")
    start = clock()
    yield
    write(f"{name} finished in {duration(clock() - start)}")


def run_cell(
    config: BenchmarkConfig,
    data: BenchmarkData,
    strategy: str,
    seed: int,
    out: Path,
    progress: bool = False,
) -> dict:
    """Run (or resume) one strategy × seed: every target in order; returns the cell record."""
    from personalize.agent import Agent

    cell_dir = out / "cells" / strategy / f"seed{seed}"
    done = out / "cells" / strategy / f"seed{seed}.json"
    finished = _read_json(done)
    if finished is not None:
        return finished
    cell_dir.mkdir(parents=True, exist_ok=True)
    steps: list[dict] = _read_json(cell_dir / "steps.json") or []
    agent_dir = cell_dir / "agent"
    m = len(data.targets)
    if len(steps) == m:
        return _finish_cell(strategy, seed, data, steps, done, agent_dir)
    if steps and (agent_dir / "manifest.json").is_file():
        agent = Agent.load(agent_dir)
        learned_names = [s.name for s in agent.speakers]
        steps = [s for s in steps if s["speaker"] in learned_names]
    else:
        steps = []
        shutil.rmtree(agent_dir, ignore_errors=True)
        agent = Agent.load(out / "source")
        agent.save(agent_dir)
    settings = dict(config.strategy_settings.get(strategy, {}))
    settings.setdefault("seed", seed)
    if config.iterations is not None:
        settings.setdefault("iterations", config.iterations)
    settings["holdout"] = config.holdout
    # Every strategy learns a target from the same seed's subset (the baselines' too).
    tasks = [
        Task(name, train.subset(minutes=config.minutes, seed=seed), test)
        for name, train, test in data.targets
    ]
    if len(steps) < m and tasks[len(steps)].name in agent.registry:
        # Learned and committed, but the step record was lost in a crash: redo cleanly.
        agent.rollback(agent.history[-2]["version"])

    def record(step) -> None:
        report = step.report
        np.savez_compressed(cell_dir / f"poses_exp{step.index}.npz", **step.poses)
        steps.append(
            {
                "speaker": step.task.name,
                "seconds": report.seconds,
                "iterations": report.iterations,
                "losses": report.losses,
                "memory_bytes": report.memory_bytes,
                "keeps": agent.registry.get(step.task.name).memory_kind,
                "config": report.config,
                "row": step.row,
            }
        )
        _write_json(cell_dir / "steps.json", steps)

    def label(i: int, task: Task) -> str:
        return f"{strategy} seed {seed}: {task.name} ({i + 1}/{m})"

    continual_run(
        agent,
        tasks,
        strategy,
        settings,
        done=[s["row"] for s in steps],
        label=label if progress else None,
        on_step=record,
        motion_segment=config.match_motion,
        motion_audio_weight=config.match_audio_weight,
    )
    return _finish_cell(strategy, seed, data, steps, done, agent_dir)


def _finish_cell(strategy, seed, data, steps, done: Path, agent_dir: Path) -> dict:
    m = len(data.targets)
    record = {
        "strategy": strategy,
        "seed": seed,
        "speakers": [n for n, _, _ in data.targets],
        # steps recorded before a metric existed have no row of it: NaN (a blank cell)
        "R": {k: r.tolist() for k, r in r_matrices([s["row"] for s in steps], m).items()},
        "seconds": [s["seconds"] for s in steps],
        "memory_bytes": steps[-1]["memory_bytes"],
        "keeps": steps[-1]["keeps"],
        "config": steps[-1]["config"],
    }
    _write_json(done, record)
    shutil.rmtree(agent_dir, ignore_errors=True)  # the cell is done; keep the JSON and poses
    return record


def _report_finished(config: BenchmarkConfig, out: Path, report: bool) -> dict:
    """The finished cells of ``config``'s strategies and seeds, reported without training."""
    cells = [
        cell
        for strategy in config.strategies
        for seed in config.seeds
        if (cell := _read_json(out / "cells" / strategy / f"seed{seed}.json")) is not None
    ]
    if not cells:
        raise ConfigError(f"{out} holds no finished cell of these strategies and seeds")
    done_seeds = sorted({c["seed"] for c in cells})
    current = config.model_copy(update={"seeds": done_seeds}).model_dump(mode="json")
    total = float(sum(sum(c["seconds"]) for c in cells))
    result = {"config": current, "cells": cells, "seconds": total}
    data = None
    if (out / "source" / "manifest.json").is_file():  # baselines need the source (no training)
        data = load_benchmark_data(config)
        result["baselines"] = [_baselines(config, data, out, seed) for seed in done_seeds]
    if report:
        from personalize.benchmark.report import write_report

        write_report(result, out, data or load_benchmark_data(config))
    return result


def _shared(config: dict) -> dict:
    """The part of a run's configuration that every cell depends on."""
    shared = {k: v for k, v in config.items() if k not in ("strategies", "seeds")}
    shared.setdefault("holdout", 0.2)  # saved before the setting existed: learn_speaker's default
    shared.setdefault("match_motion", None)  # saved before the setting existed: off
    # saved before the speech term existed: matched on poses alone
    shared.setdefault("match_audio_weight", None if shared["match_motion"] is None else 0.0)
    return shared


_WORKER: dict = {}
"""Per worker process: the benchmark's config and data, loaded once by ``_init_worker``."""


def _init_worker(config_json: str, threads: int, lines: bool = False, bars: bool = False) -> None:
    from personalize.threads import configure_threads

    configure_threads(threads)
    config = BenchmarkConfig.model_validate_json(config_json)
    _WORKER.update(config=config, data=load_benchmark_data(config), lines=lines, bars=bars)


def _cell_job(strategy: str, seed: int, out: str, position: tuple[int, int]) -> dict:
    return _logged_cell(_WORKER["config"], _WORKER["data"], strategy, seed, Path(out),
                        position, lines=_WORKER["lines"], bars=_WORKER["bars"])  # fmt: skip


def _logged_cell(
    config: BenchmarkConfig,
    data: BenchmarkData,
    strategy: str,
    seed: int,
    out: Path,
    position: tuple[int, int],
    *,
    lines: bool,
    bars: bool,
) -> dict:
    """:func:`run_cell` (its loops' progress when ``bars``), between :func:`cell_lines` when
    ``lines`` and the cell is not finished on disk already (those load silently)."""
    if not lines or (out / "cells" / strategy / f"seed{seed}.json").is_file():
        return run_cell(config, data, strategy, seed, out, bars)
    with cell_lines(strategy, seed, position):
        return run_cell(config, data, strategy, seed, out, bars)


def _run_cells_in_parallel(
    config: BenchmarkConfig, keys: list[tuple[str, int]], out: Path, workers: int, progress: bool
) -> dict[tuple[str, int], dict]:
    """Run cells in ``workers`` processes, each with an equal share of the CPU threads.

    With ``progress``, every worker writes its cells' :func:`cell_lines` and, when stderr is
    not a terminal (a log), its loops' plain progress lines; live bars of several processes
    would overwrite each other on a terminal, so there they show none.
    """
    from concurrent.futures import as_completed

    from personalize.workers import process_pool

    threads = max(1, available_cores() // workers)
    done: dict[tuple[str, int], dict] = {}
    from personalize.progress import _stderr_is_terminal, say

    bars = progress and not _stderr_is_terminal()  # in a log: the loops' plain lines
    with process_pool(
        workers, _init_worker, (config.model_dump_json(), threads, progress, bars)
    ) as pool:
        futures = {
            pool.submit(_cell_job, s, seed, str(out), (k + 1, len(keys))): (s, seed)
            for k, (s, seed) in enumerate(keys)
        }
        try:
            for future in as_completed(futures):
                key = futures[future]
                done[key] = future.result()
                if progress:
                    say(f"benchmark: {len(done)}/{len(keys)} cells finished "
                         f"(last: {key[0]} seed {key[1]})")  # fmt: skip
        except BaseException:
            # A failed cell or an interrupt: start no more cells (finished ones stay on disk).
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return done


def run_benchmark(
    config: BenchmarkConfig | None = None,
    out: str | Path = "benchmark-out",
    *,
    progress: bool = False,
    report: bool = True,
    finished_only: bool = False,
    workers: int = 1,
) -> dict:
    """Run every (strategy, seed) cell, resuming finished ones, and write the report.

    With ``finished_only``, nothing is trained: the report covers the cells that are already
    finished (e.g. while other processes are still running the remaining seeds). With
    ``workers`` > 1, cells run in that many processes at once, each with an equal share of the
    CPU threads (cells are independent, so the results are those of one process).

    Raises:
        ConfigError: if ``out`` holds a run with a different configuration, or a strategy is
            unknown.
    """
    from personalize import strategies

    config = config or BenchmarkConfig()
    for name in config.strategies:
        strategies.get_strategy(name)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    saved = _read_json(out / "config.json")
    current = config.model_dump(mode="json")
    # Cells are independent files, so a run may be resumed with more (or fewer) strategies or
    # seeds; everything that changes what a cell computes must match.
    if saved is not None and _shared(saved) != _shared(current):
        raise ConfigError(
            f"{out} holds a benchmark run with another configuration; use a new --out or the "
            "same options (strategies and seeds may differ) to resume it"
        )
    if finished_only:
        return _report_finished(config, out, report)
    data = load_benchmark_data(config)
    for name, train, _ in data.targets:
        if train.num_windows(WINDOW, WINDOW) < round(config.minutes * 60 * 15 / WINDOW):
            raise DataError(f"speaker {name!r} has less than {config.minutes} min of train data")
    # Written once the data loads: a run refused for its data (a bad corpus size, too few
    # minutes) leaves no config behind that would block the corrected rerun of the same --out.
    _write_json(out / "config.json", current)
    start = time.perf_counter()
    _source_agent(config, data, out, progress)
    baselines = [_baselines(config, data, out, seed) for seed in config.seeds]
    keys = cell_order(config.strategies, config.seeds)
    if workers > 1:
        by_cell = _run_cells_in_parallel(config, keys, out, workers, progress)
    else:
        by_cell = {
            (s, seed): _logged_cell(
                config, data, s, seed, out, (k + 1, len(keys)), lines=progress, bars=progress
            )  # fmt: skip
            for k, (s, seed) in enumerate(keys)
        }
    cells = [by_cell[s, seed] for s in config.strategies for seed in config.seeds]
    result = {"config": current, "cells": cells, "seconds": time.perf_counter() - start,
              "baselines": baselines}  # fmt: skip
    if report:
        from personalize.benchmark.report import write_report

        write_report(result, out, data)
    return result
