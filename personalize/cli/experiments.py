"""Experiment commands: the demo on the synthetic corpus, and the continual benchmark."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from personalize.cli.options import (
    DATA,
    OUTPUT,
    TRAINING,
    iterations_option,
    json_flag,
    match_audio_option,
    match_audio_weight,
    seed_option,
    split_names,
)
from personalize.cli.output import fmt, out, print_json, progress_label
from personalize.errors import ConfigError, DataError

DEMO_PRETRAIN_ITERATIONS = 1000
"""``personalize demo --pretrain-iterations`` default: :data:`personalize.demo.PRETRAIN_ITERATIONS`
(repeated here so that ``personalize --help`` does not import torch; a test keeps them equal)."""


def demo(
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Folder to write the agent, scores and pictures to.",
            rich_help_panel=OUTPUT,
        ),
    ] = Path("personalize-demo"),
    iterations: Annotated[
        int | None,
        iterations_option("Training iterations per new speaker (default: the strategy's, 600)."),
    ] = None,
    pretrain_iterations: Annotated[
        int,
        typer.Option(
            help="Iterations to pretrain the source model (when not cached).",
            min=1,
            rich_help_panel=TRAINING,
        ),
    ] = DEMO_PRETRAIN_ITERATIONS,
    strategy: Annotated[
        str | None,
        typer.Option(
            help="Strategy to learn speakers with (default: the best available of "
            "cdiffgan, replay, finetune).",
            rich_help_panel=TRAINING,
        ),
    ] = None,
    minutes: Annotated[
        float,
        typer.Option(help="Minutes of data per new speaker.", rich_help_panel=TRAINING),
    ] = 2.0,
    seed: Annotated[int, seed_option("Seed of the corpus, the subsets and training.")] = 0,
    cache: Annotated[
        bool,
        typer.Option(
            "--cache/--no-cache",
            help="Reuse the pretrained source model cached "
            "under $PERSONALIZE_CACHE (default ~/.cache/personalize).",
            rich_help_panel=TRAINING,
        ),
    ] = True,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite",
            help="Replace an earlier demo in the --out folder.",
            rich_help_panel=OUTPUT,
        ),
    ] = False,
    estimate: Annotated[
        bool,
        typer.Option(
            "--estimate/--no-estimate",
            help="Before training, time a few iterations on a throwaway model (a few seconds) "
            "and print the estimated wall time; the results are the same either way.",
            rich_help_panel=OUTPUT,
        ),
    ] = True,
) -> None:
    """Run the main job on the embedded synthetic corpus.

    Prints its plan and an estimate of its wall time on this machine, pretrains (or loads
    from the cache) a source model, learns the 4 target speakers one after another from 2
    minutes each, prints per-speaker PCK/FID after every step, writes the agent, scores.json
    (the R matrices), an animation and hand heat maps to --out, and ends with the commands
    to try next.
    """
    from personalize import demo as _demo  # torch: only when the demo runs

    _demo.run_demo(
        out_dir,
        iterations=iterations,
        pretrain_iterations=pretrain_iterations,
        strategy=strategy,
        minutes=minutes,
        seed=seed,
        cache=cache,
        overwrite=overwrite,
        console=out,
        progress=bool(progress_label("demo")),
        estimate=estimate,
    )


def benchmark(
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Folder for the run (a rerun with the same options resumes).",
            rich_help_panel=OUTPUT,
        ),
    ],
    data: Annotated[
        Path | None,
        typer.Option(
            help="A PATS root or a speaker-folder data dir (default: the synthetic corpus).",
            rich_help_panel=DATA,
        ),
    ] = None,
    strategies_: Annotated[
        str | None,
        typer.Option(
            "--strategies",
            help="Comma-separated strategies (default: all built-in).",
            rich_help_panel=TRAINING,
        ),
    ] = None,
    minutes: Annotated[
        float,
        typer.Option(
            help="Minutes of data per new speaker (2 or 10 published).", rich_help_panel=DATA
        ),
    ] = 2.0,
    seeds: Annotated[
        int,
        typer.Option(
            help="Number of seeds (different low-resource subsets).",
            min=1,
            rich_help_panel=TRAINING,
        ),
    ] = 3,
    seed: Annotated[int, seed_option("First seed; the run uses SEED .. SEED+SEEDS-1.")] = 0,
    iterations: Annotated[
        int | None, iterations_option("Iterations per experience (default: each strategy's).")
    ] = None,
    pretrain_iterations: Annotated[
        int | None, iterations_option("Source-model iterations (default: the preset's).")
    ] = None,
    preset: Annotated[
        str, typer.Option(help="Model size preset.", rich_help_panel=TRAINING)
    ] = "cpu",
    source: Annotated[
        str | None,
        typer.Option(
            help="Source speaker (required for a speaker-folder data dir).", rich_help_panel=DATA
        ),
    ] = None,
    targets: Annotated[
        str | None,
        typer.Option(help="Comma-separated new speakers, in learning order.", rich_help_panel=DATA),
    ] = None,
    holdout: Annotated[
        float,
        typer.Option(
            help="Fraction of each subset kept out of training (0: train on all of it).",
            rich_help_panel=TRAINING,
        ),
    ] = 0.0,
    source_minutes: Annotated[
        float | None,
        typer.Option(
            help="Training minutes of the synthetic source speaker (default: the corpus's 20).",
            rich_help_panel=DATA,
        ),
    ] = None,
    match_motion: Annotated[
        int | None,
        typer.Option(
            "--match-motion",
            metavar="FRAMES",
            min=2,
            help="Score after motion matching with segments of FRAMES frames against each "
            "speaker's own training subset (personalize.matching; off: the published protocol).",
            rich_help_panel=OUTPUT,
        ),
    ] = None,
    match_audio: Annotated[float | None, match_audio_option(OUTPUT)] = None,
    finished_only: Annotated[
        bool,
        typer.Option(
            "--finished-only",
            help="Train nothing: report the cells of --out that are already finished.",
            rich_help_panel=OUTPUT,
        ),
    ] = False,
    workers: Annotated[
        int,
        typer.Option(
            help="Cells run at once, in separate processes sharing the CPU threads.",
            min=1,
            rich_help_panel=TRAINING,
        ),
    ] = 1,
    as_json: Annotated[bool, json_flag("the summary")] = False,
) -> None:
    """Run the continual benchmark: every strategy x seed, R matrices, report.md and plots."""
    from personalize.benchmark import BenchmarkConfig, run_benchmark, summarize

    settings: dict[str, Any] = {
        "minutes": minutes,
        "seeds": list(range(seed, seed + seeds)),
        "iterations": iterations,
        "pretrain_iterations": pretrain_iterations,
        "preset": preset,
        "data": str(data) if data is not None else None,
        "source": source,
        "targets": split_names(targets, "--targets"),
        "holdout": holdout,
        "match_motion": match_motion,
    }
    audio_weight = match_audio_weight(match_audio, match_motion is not None)  # refuses it alone
    if match_motion is not None:
        settings["match_audio_weight"] = audio_weight
    if source_minutes is not None:
        if data is not None:
            raise ConfigError(
                "--source-minutes sizes the synthetic corpus; it cannot go with --data"
            )
        settings["corpus_sizes"] = {"source_minutes": source_minutes}
    chosen = split_names(strategies_, "--strategies")
    if chosen is not None:
        settings["strategies"] = chosen
    try:
        config = BenchmarkConfig(**settings)
    except ValueError as error:
        raise ConfigError(f"invalid benchmark options: {error}") from None
    if data is not None and not data.is_dir():
        raise DataError(f"data folder {str(data)!r} does not exist")
    result = run_benchmark(
        config,
        out_dir,
        # A bar on a terminal, plain lines in a log (stderr either way); none with --json.
        progress=not as_json and not finished_only,
        finished_only=finished_only,
        workers=workers,
    )
    summary = summarize(result)
    if as_json:
        print_json({"out": str(out_dir), "summary": summary, "seconds": result["seconds"]})
        return
    table = Table(
        title=f"benchmark ({minutes:g} min per speaker, {seeds} seed(s))", title_justify="left"
    )
    for col in (
        "strategy",
        "keeps",
        "final PCK ↑",
        "final FID ↓",
        "forget PCK ↓",
        "forget FID ↓",
        "time",
    ):
        table.add_column(col, justify="left" if col in ("strategy", "keeps") else "right")
    for name, entry in summary.items():
        mean = entry["mean"]
        table.add_row(
            name,
            entry["keeps"],
            fmt(mean["final_pck"]),
            fmt(mean["final_fid"]),
            fmt(mean["forget_pck"]),
            fmt(mean["forget_fid"]),
            f"{mean['seconds']:.0f} s",
        )
    out.print(table)
    out.print(f"report: {out_dir / 'report.md'}", markup=False, soft_wrap=True)
