"""Agent lifecycle commands: pretrain, add-speaker, speakers, history, forget, rollback, gc,
and the strategies add-speaker can use.

Commands that change an agent hold its lock from loading to committing (:func:`locked`), so
concurrent invocations queue up instead of losing an update.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from personalize.cli.inputs import held_out_data, load_agent, load_data, locked, take_minutes
from personalize.cli.options import (
    DATA,
    TRAINING,
    AgentDir,
    Wait,
    check_minutes,
    iterations_option,
    json_flag,
    license_option,
    parse_settings,
    seed_option,
)
from personalize.cli.output import (
    err,
    fmt,
    human_bytes,
    out,
    print_json,
    progress_label,
    scores_table,
    spinner,
    warnings_as_notes,
)
from personalize.errors import ConfigError, DataError


def pretrain(
    agent_dir: Annotated[
        Path, typer.Argument(metavar="AGENT_DIR", help="Folder to create the agent in.")
    ],
    data: Annotated[
        Path,
        typer.Option(
            help="A data folder (SPEAKER/train, SPEAKER/test) or a PATS root.",
            rich_help_panel=DATA,
        ),
    ],
    speaker: Annotated[
        list[str],
        typer.Option(
            help="Source speaker(s) to pretrain on; repeat for several.", rich_help_panel=DATA
        ),
    ],
    preset: Annotated[
        str,
        typer.Option(help="Model size preset: cpu (default) or paper.", rich_help_panel=TRAINING),
    ] = "cpu",
    iterations: Annotated[
        int | None, iterations_option("Training iterations (default: the preset's schedule).")
    ] = None,
    seed: Annotated[int, seed_option("Seed of initialization and sampling.")] = 0,
    device: Annotated[
        str | None,
        typer.Option(
            help="Torch device (default: CUDA when present, else CPU).", rich_help_panel=TRAINING
        ),
    ] = None,
    license: Annotated[
        str, license_option("License / consent note recorded for the source speakers.")
    ] = "",
    keep_inputs_minutes: Annotated[
        float,
        typer.Option(
            help="Minutes of each source speaker's audio features to keep (never poses), so "
            "that cdiffgan rehearses the source speakers too (all of them when a speaker has "
            "less; 0: keep nothing, the published protocol).",
            min=0.0,
            rich_help_panel=TRAINING,
        ),
    ] = 2.0,  # agent.SOURCE_KEEP_INPUTS_MINUTES (not imported: --help stays light)
    as_json: Annotated[bool, json_flag("the result")] = False,
) -> None:
    """Pretrain a source model on high-resource speakers and save it as a new agent.

    Trains on `DATA/SPEAKER/train` and scores on `DATA/SPEAKER/test` when it exists.
    """
    import math

    from personalize.agent import Agent
    from personalize.training import pretrain_config

    # Settings first: a bad one is refused before the data is read.
    pretrain_config(preset=preset, iterations=iterations, seed=seed, min_iterations=1)
    if not math.isfinite(keep_inputs_minutes):
        raise ConfigError(f"--keep-inputs-minutes must be a number >= 0, got {keep_inputs_minutes}")
    if (agent_dir / "manifest.json").exists():
        raise ConfigError(
            f"{str(agent_dir)!r} already holds an agent; choose a new folder (or add speakers "
            "to it with `personalize add-speaker`)"
        )
    if agent_dir.exists() and not agent_dir.is_dir():
        raise ConfigError(f"{str(agent_dir)!r} is a file; choose a folder for the agent")
    with spinner("loading data", not as_json):
        train = [load_data(data, name, "train") for name in speaker]
        tests = [held_out_data(data, name, explain=not as_json) for name in speaker]
    validation = [t for t in tests if t is not None]
    if len(validation) != len(train):
        validation = []  # score all source speakers or none
    agent = Agent.pretrain(
        train,
        preset=preset,
        iterations=iterations,
        seed=seed,
        validation=validation or None,
        device=device,
        progress=progress_label(f"pretraining on {', '.join(speaker)}", not as_json),
        license=license,
        keep_inputs_minutes=keep_inputs_minutes,
    )
    agent.save(agent_dir)
    result = agent.pretrain_result
    baselines = {}
    if validation:
        from personalize.baselines import baseline_scores

        with spinner("scoring the baselines", not as_json):
            pairs = zip(train, validation, strict=True)  # the same source speakers, in order
            per_speaker = [baseline_scores(t, v, agent.stats) for t, v in pairs]
        baselines = {row: _mean_scores([b[row] for b in per_speaker]) for row in per_speaker[0]}
    summary = {
        "agent": str(agent_dir),
        "version": agent.version,
        "speakers": speaker,
        "preset": preset,
        "iterations": result.iterations,
        "seconds": round(result.seconds, 2),
        "validation": result.validation,
        "mean_pose_baseline": result.baseline,
        "baselines": baselines,
    }
    if as_json:
        print_json(summary)
        return
    out.print(
        f"pretrained {', '.join(speaker)} ({preset}, {result.iterations} iterations, "
        f"{result.seconds:.0f} s) → {agent_dir} (version {agent.version})",
        markup=False,
    )
    if result.validation:
        out.print(
            scores_table(
                "held-out scores",
                {
                    "model": result.validation,
                    "mean pose (baseline)": result.baseline,
                },
                {"model": baselines},
            )
        )


def _mean_scores(items: list[dict[str, float]]) -> dict[str, float]:
    """Per-key mean of score dicts (over source speakers)."""
    return {k: float(sum(d[k] for d in items) / len(items)) for k in items[0]}


def add_speaker(
    agent_dir: AgentDir,
    name: Annotated[str, typer.Argument(metavar="NAME", help="The new speaker's name.")],
    data: Annotated[
        Path | None,
        typer.Option(
            help="A folder of clip pairs, a speaker folder with train/, a data folder "
            "holding NAME/train, or a PATS root.",
            rich_help_panel=DATA,
        ),
    ] = None,
    video: Annotated[
        list[Path] | None,
        typer.Option(
            help="Instead of --data: a video of the speaker talking (repeatable); poses and "
            "speech are extracted (MediaPipe, the video extra) and a quality report printed.",
            rich_help_panel=DATA,
        ),
    ] = None,
    strategy: Annotated[
        str,
        typer.Option(
            help="Learning strategy (see `personalize strategies`).", rich_help_panel=TRAINING
        ),
    ] = "cdiffgan",
    minutes: Annotated[
        float,
        typer.Option(
            help="Minutes of data to learn from (a random subset); 0 uses all.",
            rich_help_panel=DATA,
        ),
    ] = 2.0,
    iterations: Annotated[
        int | None, iterations_option("Training iterations (default: the strategy's).")
    ] = None,
    seed: Annotated[int, seed_option("Seed of the subset and of training.")] = 0,
    settings: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="A strategy setting, e.g. --set adapted_block=decoder.2; repeatable.",
            rich_help_panel=TRAINING,
        ),
    ] = None,
    replace: Annotated[
        bool,
        typer.Option(
            "--replace",
            help="Learn again a speaker the agent already knows.",
            rich_help_panel=TRAINING,
        ),
    ] = False,
    license: Annotated[str, license_option("License / consent note for the speaker's data.")] = "",
    wait: Wait = 600.0,
    as_json: Annotated[bool, json_flag("the learning report")] = False,
) -> None:
    """Teach the agent a new speaker from a few minutes of paired audio and poses.

    The agent's lock is held from loading to committing: a second add-speaker on the same
    agent waits, then adds its speaker to the new version. A failure or kill leaves the agent
    as it was.
    """
    from personalize import strategies
    from personalize.registry import validate_speaker_name

    config: dict[str, Any] = parse_settings(settings)
    config["seed"] = seed
    if iterations is not None:
        config["iterations"] = iterations
    strategies.make_strategy(strategy, **config)  # settings first: before any data is read
    check_minutes(minutes)
    validate_speaker_name(name)
    if (data is None) == (not video):
        raise ConfigError("give the speaker's data with either --data or --video (not both)")
    for file in video or ():
        if not file.is_file():
            raise DataError(f"video {str(file)!r} does not exist or is not a file")
    with locked(agent_dir, wait, quiet=as_json):
        agent = load_agent(agent_dir)
        if name in agent.registry and not replace:  # before loading the data
            raise ConfigError(
                f"speaker {name!r} already exists in {str(agent_dir)!r}; pass --replace to "
                "learn it again"
            )
        if name not in agent.registry:
            agent.registry.check_new_name(name)
        quality: list[dict[str, Any]] = []
        if video:
            from personalize.cli.video import video_experience

            exp, quality = video_experience(video, name, quiet=as_json)
            exp = take_minutes(exp, minutes, seed)
        else:
            with spinner("loading data", not as_json):
                exp = take_minutes(load_data(data, name, "train"), minutes, seed)
        if not as_json:
            err.print(
                f"learning {name!r} from {exp.duration:.0f} s with {strategy} "
                f"(agent version {agent.version})",
                markup=False,
            )
        with warnings_as_notes():
            report = agent.learn_speaker(
                name,
                exp,
                strategy,
                replace=replace,
                license=license,
                progress=progress_label(f"learning {name} ({strategy})", not as_json),
                data_quality=quality,
                **config,
            )
    if as_json:
        print_json(report.to_dict())
        return
    out.print(
        f"learned {name!r} with {strategy}: {report.iterations} iterations in "
        f"{report.seconds:.0f} s → version {report.version}",
        markup=False,
    )
    if report.metrics:
        out.print(
            scores_table(
                "held-out slice of the new data", {name: report.metrics}, {name: report.baselines}
            )
        )
    out.print(f"memory kept for all speakers: {human_bytes(report.memory_bytes)}", markup=False)


def speakers(
    agent_dir: AgentDir,
    rescore: Annotated[
        bool,
        typer.Option(
            "--rescore",
            help="Score the speakers again on their held-out data in --data and store the "
            "scores (a new version); the agent keeps no speaker's poses, so --data is needed.",
            rich_help_panel=DATA,
        ),
    ] = False,
    data: Annotated[
        Path | None,
        typer.Option(
            help="With --rescore: a data folder (SPEAKER/test), a PATS root, or with --speaker "
            "a folder of clip pairs.",
            rich_help_panel=DATA,
        ),
    ] = None,
    speaker: Annotated[
        str | None,
        typer.Option(
            help="With --rescore: re-score only this speaker (default: every known speaker "
            "with test data in --data).",
            rich_help_panel=DATA,
        ),
    ] = None,
    wait: Wait = 600.0,
    as_json: Annotated[bool, json_flag("the registry", panel=None)] = False,
) -> None:
    """List the speakers an agent knows, in learning order, with their scores and when they
    were measured.

    Scores are those of learning time until `--rescore --data DIR` measures them again on
    DIR's held-out data and stores them as a new version; the `scored` column says when.
    """
    rescored: list[str] = []
    skipped: dict[str, str] = {}
    if rescore:
        if data is None:
            raise ConfigError(
                "--rescore needs held-out data: the agent keeps no speaker's poses; pass "
                "--data DIR (a folder of SPEAKER/test folders, or a PATS root), or --speaker "
                "NAME --data DIR"
            )
        with locked(agent_dir, wait, quiet=as_json):
            agent = load_agent(agent_dir)
            with spinner("loading test data", not as_json):
                tests, skipped = _rescore_data(agent, data, speaker)
            with spinner(f"re-scoring {', '.join(tests)}", not as_json):
                agent.rescore(tests)
            rescored = list(tests)
    elif data is not None or speaker is not None:
        raise ConfigError("--data and --speaker are for --rescore; add --rescore to re-score")
    else:
        agent = load_agent(agent_dir)
    if as_json:
        described = agent.describe()
        if rescore:
            described.update(rescored=rescored, not_rescored=skipped)
        print_json(described)
        return
    if rescore:
        out.print(
            f"re-scored {', '.join(rescored)} on {data} → version {agent.version}", markup=False
        )
        for name, why in skipped.items():
            out.print(f"not re-scored: {name}: {why}", markup=False)
    from rich import box

    # Title and legend are lines of their own: inside the table, rich widens the columns to
    # their length (a long agent path made every row wrap at 80 columns).
    out.print(
        f"{agent_dir} — version {agent.version}, preset {agent.model.config.preset}", markup=False
    )
    table = Table(
        box=box.SIMPLE_HEAD,
        padding=0,  # the box's blank divider is the one space between columns: fits 80 columns
        pad_edge=False,
        show_edge=False,
    )
    right = ("data", "PCK ↑", "FID ↓")
    for col in ("speaker", "strategy", "data", "PCK ↑", "FID ↓", "kept", "learned", "scored"):
        table.add_column(
            col,
            justify="right" if col in right else "left",
            no_wrap=col != "speaker",
            overflow="fold",
        )
    for s in agent.speakers:
        kept = (
            "nothing"
            if s.memory_kind == "nothing"
            else f"{s.memory_kind.removeprefix('real ')} {human_bytes(s.memory_bytes)}"
        )
        scored = "at learning" if s.scored_at is None else _day(s.scored_at)
        table.add_row(
            s.name,
            s.strategy,
            f"{s.data_seconds / 60:.1f} min",
            fmt(s.metrics.get("pck")),
            fmt(s.metrics.get("fid")),
            kept,
            _day(s.learned_at),
            scored if s.metrics else "—",
        )
    out.print(table)
    out.print(
        "PCK ↑ higher is better, FID ↓ lower is better (docs/metrics.md); scored: the day (UTC)"
        " they were measured, at learning or by `personalize speakers --rescore`",
        markup=False,
    )


def _day(iso: str) -> str:
    """An ISO time as a table cell: the date only, so that the table fits 80 columns (the
    times to the second are in ``--json`` and ``personalize history``)."""
    return iso[:10]


def _rescore_data(
    agent: Any, data: Path, speaker: str | None
) -> tuple[dict[str, Any], dict[str, str]]:
    """The held-out data ``--rescore`` scores each speaker on, and why the others have none.

    Returns:
        (speaker → test experience, speaker → the reason it cannot be re-scored).

    Raises:
        UnknownSpeakerError: ``speaker`` is not known to the agent.
        DataError: no speaker of the agent has test data in ``data`` (naming each reason).
    """
    from personalize.cli.core import one_line
    from personalize.data.speaker_dir import list_speakers

    if speaker is not None:
        agent.registry.get(speaker)
        return {speaker: load_data(data, speaker, "test")}, {}
    in_data = set(list_speakers(data))
    tests: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    for name in agent.registry.names():
        if name not in in_data:
            skipped[name] = f"no {name} folder in {str(data)!r}"
            continue
        try:
            found = held_out_data(data, name)
        except DataError as error:
            skipped[name] = one_line(str(error))
            continue
        if found is None:
            skipped[name] = f"no test data of {name} in {str(data)!r}"
        else:
            tests[name] = found
    if not tests:
        reasons = "; ".join(f"{name}: {why}" for name, why in skipped.items())
        raise DataError(f"nothing to re-score in {str(data)!r} ({reasons})")
    return tests, skipped


def list_strategies(
    as_json: Annotated[bool, json_flag("the list", panel=None)] = False,
) -> None:
    """List the registered learning strategies and what each keeps of old speakers."""
    from personalize import strategies as registry

    rows = [
        {"name": name, "keeps": cls.keeps, "summary": cls.summary or (cls.__doc__ or "").strip()}
        for name, cls in sorted(registry.available().items())
    ]
    if as_json:
        print_json(rows)
        return
    table = Table(title="strategies", title_justify="left")
    for col in ("name", "keeps of old speakers", "summary"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["name"], r["keeps"], r["summary"])
    out.print(table)


def forget(
    agent_dir: AgentDir,
    name: Annotated[str, typer.Argument(metavar="NAME", help="The speaker to remove.")],
    erase: Annotated[
        bool,
        typer.Option(
            "--erase",
            help="Also rewrite every earlier version without the speaker (record, kept data, "
            "adapter, style rows) and remove the old files: for consent withdrawn.",
        ),
    ] = False,
    wait: Wait = 600.0,
) -> None:
    """Remove a speaker: its registry entry, kept data and style row (a new version).

    Earlier versions still hold the speaker (a rollback brings it back) unless --erase, which
    rewrites the whole history without it; see docs/cli.md.
    """
    with locked(agent_dir, wait):
        agent = load_agent(agent_dir)
        agent.forget_speaker(name, erase=erase)
    done = f"erased {name!r} from every version" if erase else f"forgot {name!r}"
    out.print(
        f"{done} → version {agent.version}; speakers: "
        f"{', '.join(agent.registry.names()) or 'none'}",
        markup=False,
    )


def gc(
    agent_dir: AgentDir,
    wait: Wait = 600.0,
    as_json: Annotated[bool, json_flag("what was removed", panel=None)] = False,
) -> None:
    """Remove what no version needs: temporary files of killed commits and unreferenced blobs.

    Never removes anything a version refers to; a corrupt agent is refused, not cleaned.
    """
    from personalize.storage import collect_garbage

    with locked(agent_dir, wait, quiet=as_json):
        report = collect_garbage(agent_dir, timeout=wait)
    if as_json:
        print_json(report.to_dict())
        return
    out.print(
        f"removed {report.count} file(s), {human_bytes(report.bytes)} from {agent_dir}",
        markup=False,
    )


def history(
    agent_dir: AgentDir,
    as_json: Annotated[bool, json_flag("the versions", panel=None)] = False,
) -> None:
    """List the agent's versions: number, time, action and speakers."""
    agent = load_agent(agent_dir)
    if as_json:
        print_json(agent.history)
        return
    table = Table(title=f"{agent_dir} — current version {agent.version}", title_justify="left")
    for col in ("version", "created", "action", "speakers"):
        table.add_column(col, justify="right" if col == "version" else "left")
    for v in agent.history:
        table.add_row(
            str(v["version"]),
            v["created"][:19].replace("T", " "),
            v["action"],
            ", ".join(v["speakers"]),
        )
    out.print(table)


def rollback(
    agent_dir: AgentDir,
    version: Annotated[
        int, typer.Argument(metavar="VERSION", help="The version to make current again.")
    ],
    wait: Wait = 600.0,
) -> None:
    """Make an earlier version current again (recorded as a new version)."""
    with locked(agent_dir, wait):
        agent = load_agent(agent_dir)
        agent.rollback(version)
    out.print(
        f"rolled back to version {version} → version {agent.version}; speakers: "
        f"{', '.join(agent.registry.names()) or 'none'}",
        markup=False,
    )
