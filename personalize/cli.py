"""The ``personalize`` command line (SPEC 9): create agents, add speakers, generate, evaluate.

Every command has ``--help``. A user mistake (a :class:`~personalize.errors.PersonalizeError`,
a missing file) prints one ``error: ...`` line on stderr and exits with code 1; an interrupt
prints ``interrupted; the agent is unchanged`` and exits with 130. Commands that change an
agent hold its lock from loading to committing, so concurrent invocations queue up instead of
losing an update.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.table import Table
from typer.core import TyperGroup

from personalize import __version__
from personalize import demo as _demo
from personalize.errors import ConfigError, DataError, PersonalizeError, UnknownSpeakerError

if TYPE_CHECKING:  # pragma: no cover
    from personalize.agent import Agent
    from personalize.data.experience import Experience

INTERRUPTED = "interrupted; the agent is unchanged"
"""What an interrupted command prints (exit code 130)."""

EXIT_ERROR = 1
EXIT_INTERRUPTED = 130

out = Console(highlight=False)
err = Console(stderr=True, highlight=False)

_DATA = "Data"
_TRAIN = "Training"
_OUT = "Output"
_STORE = "Agent storage"


def _one_line(message: str) -> str:
    """Collapse a multi-line message into one line."""
    parts = [p.strip() for p in str(message).splitlines() if p.strip()]
    return "; ".join(parts) or "unknown error"


def _fail(message: str, code: int = EXIT_ERROR) -> typer.Exit:
    """Print ``error: message`` on stderr and return the exit to raise."""
    typer.echo(f"error: {_one_line(message)}", err=True)
    return typer.Exit(code)


class _Group(TyperGroup):
    """Turns user errors into one stderr line and exit 1, interrupts into exit 130."""

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except PersonalizeError as error:
            raise _fail(str(error)) from None
        except OSError as e:  # a missing or unwritable user path, a full disk
            what = f": {e.filename}" if e.filename else ""
            raise _fail(f"{e.strerror or e}{what}") from None
        except KeyboardInterrupt:
            typer.echo(INTERRUPTED, err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None


app = typer.Typer(
    name="personalize",
    cls=_Group,
    help="Continual personalization of co-speech gesture generation: teach one agent new "
    "speakers from about 2 minutes of their data each, without forgetting the earlier ones.",
    no_args_is_help=True,
    rich_markup_mode="markdown",
    add_completion=False,
    pretty_exceptions_show_locals=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"personalize {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print the version and exit.", callback=_version, is_eager=True
        ),
    ] = False,
    threads: Annotated[
        int | None,
        typer.Option(
            help="CPU threads for torch (default: torch's choice; 1 is best on a busy machine).",
            envvar="PERSONALIZE_THREADS",
            min=1,
        ),
    ] = None,
) -> None:
    """Continual personalization of co-speech gesture generation."""
    if threads is not None:
        import torch

        torch.set_num_threads(threads)


AgentDir = Annotated[Path, typer.Argument(metavar="AGENT_DIR", help="The agent directory.")]
"""The AGENT_DIR argument every agent command takes."""


# ----------------------------------------------------------------------------------- helpers


def _print_json(data: Any) -> None:
    """Write ``data`` as strict JSON on stdout (NaN/inf become null; no rich markup)."""
    text = json.dumps(_finite(data), indent=2, sort_keys=True, default=_json_default)
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def _fmt(value: Any, digits: int = 3) -> str:
    """A number for a table cell ('—' for missing)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if isinstance(value, float):
        return f"{value:.1f}" if abs(value) >= 100 else f"{value:.{digits}f}"
    return str(value)


def _bytes(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def _bar(label: str, enabled: bool = True) -> str | bool:
    """A progress-bar label for the Agent's methods, or False when stdout is not a terminal."""
    return label if enabled and out.is_terminal else False


@contextmanager
def _spinner(label: str, enabled: bool = True) -> Iterator[None]:
    """A transient spinner on stderr for steps of unknown length."""
    if not enabled:
        yield
        return
    with err.status(label, spinner="dots"):
        yield


def _check_agent_dir(path: Path) -> None:
    """Raise a clean error unless ``path`` holds an agent (before anything creates it)."""
    from personalize.storage import read_manifest

    read_manifest(path)


def _load(path: Path) -> Agent:
    from personalize.agent import Agent

    return Agent.load(path)


@contextmanager
def _locked(path: Path, wait: float = 600.0, quiet: bool = False) -> Iterator[None]:
    """Hold the agent's lock; say so on stderr when another process has it first."""
    from personalize.storage import agent_lock

    _check_agent_dir(path)
    with ExitStack() as stack:
        try:
            stack.enter_context(agent_lock(path, timeout=0))
        except PersonalizeError:
            if not quiet:
                err.print(
                    f"waiting for another process to finish with {str(path)!r} "
                    f"(up to {wait:.0f} s)…",
                    markup=False,
                )
            stack.enter_context(agent_lock(path, timeout=wait))
        yield


def _has_audio_files(folder: Path) -> bool:
    from personalize.data.speaker_dir import AUDIO_SUFFIXES

    return any(f.is_file() and f.suffix.lower() in AUDIO_SUFFIXES for f in folder.iterdir())


def _load_data(data: Path, speaker: str, split: str = "train") -> Experience:
    """One speaker's data from ``--data``.

    ``data`` may be a PATS root, a data folder holding ``<speaker>/<split>/``, a speaker folder
    holding ``<split>/``, or a folder of clip pairs.

    Raises:
        DataError, UnknownSpeakerError: naming what was found instead.
    """
    from personalize.data.speaker_dir import (
        SPLIT_NAMES,
        list_speakers,
        load_speaker,
        load_speaker_dir,
    )

    if not data.exists():
        raise DataError(f"data folder {str(data)!r} does not exist")
    if not data.is_dir():
        raise DataError(f"--data must be a folder, got the file {str(data)!r}")
    if (data / "processed").is_dir():
        return load_speaker(data, speaker, split)
    folder = data / speaker
    if folder.is_dir():
        if any((folder / s).is_dir() for s in SPLIT_NAMES):
            return load_speaker(data, speaker, split)
        return load_speaker_dir(folder, speaker)
    if (data / split).is_dir():
        return load_speaker_dir(data / split, speaker)
    if not _has_audio_files(data):
        known = list_speakers(data)
        if known:
            raise UnknownSpeakerError(
                f"speaker {speaker!r} is not in {str(data)!r}; known speakers: {', '.join(known)}"
            )
    return load_speaker_dir(data, speaker)


def _test_data(data: Path, speaker: str, note: bool = False) -> Experience | None:
    """``speaker``'s held-out test data in a data folder or PATS root (None when it has none)."""
    from personalize.data.speaker_dir import load_speaker

    if (data / "processed").is_dir():
        try:
            return load_speaker(data, speaker, "test")
        except DataError as error:  # e.g. no interval of the speaker falls in the test split
            if note:
                err.print(f"note: no test data for {speaker!r}: {error}", markup=False)
            return None
    if (data / speaker / "test").is_dir():
        return load_speaker(data, speaker, "test")
    return None


def _train_data(data: Path, speaker: str, note: bool = False) -> Experience | None:
    """``speaker``'s train split in a data folder or PATS root, for the baselines (None when
    there is none: a folder of test clips alone)."""
    from personalize.data.speaker_dir import load_speaker

    where = None
    if (data / "processed").is_dir() or (data / speaker / "train").is_dir():
        try:
            return load_speaker(data, speaker, "train")
        except (DataError, UnknownSpeakerError) as error:
            where = _one_line(str(error))
    if note:
        why = where or f"no {speaker}/train folder in {str(data)!r}"
        err.print(f"note: no baselines for {speaker!r}: {why}", markup=False)
    return None


def _mean_scores(items: list[dict[str, float]]) -> dict[str, float]:
    """Per-key mean of score dicts (over source speakers)."""
    return {k: float(sum(d[k] for d in items) / len(items)) for k in items[0]}


def _take_minutes(exp: Experience, minutes: float, seed: int) -> Experience:
    """A ``minutes`` subset of ``exp`` (0: all of it), with a hint when there is too little."""
    if minutes < 0 or not math.isfinite(minutes):
        raise ConfigError(f"--minutes must be 0 (all data) or positive, got {minutes}")
    if minutes == 0:
        return exp
    try:
        return exp.subset(minutes=minutes, seed=seed)
    except DataError as error:
        raise DataError(
            f"{error}; pass a smaller --minutes, or --minutes 0 to use all of it"
        ) from None


def _parse_settings(items: list[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` strings → settings (VALUE parsed as JSON when it is valid JSON)."""
    settings: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        settings[key.strip().replace("-", "_")] = value
    return settings


_TABLE_COLUMNS = (
    ("pck", "PCK ↑"), ("l1", "L1 ↓"), ("fid", "FID ↓"), ("w1_speed", "W1 ↓"), ("bc", "BC"),
    ("diversity", "div"), ("grounding_pck", "gPCK ↑"), ("grounding_bc", "gBC ↑"),
)  # fmt: skip
"""Score-table columns: the SPEC 6 scores, then the motion scores (short headers, so that the
table fits 80 columns; the caption spells them out)."""

_TABLE_CAPTION = (
    "W1: speed W1 distance; BC: beat consistency (best: the truth's); div: diversity ratio "
    "(1: the truth's spread); gPCK, gBC: grounding gap, own speech minus another clip's"
)

_BASELINE_ROWS = ("median", "retrieval", "source", "truth")
"""Baseline rows shown under a speaker (see personalize.baselines)."""


def _scores_table(
    title: str,
    rows: dict[str, dict[str, float]],
    baselines: dict[str, dict[str, dict[str, float]]] | None = None,
) -> Table:
    """One row per speaker (or model), each followed by its baselines' rows, dimmed.

    Missing scores (older records, or a truth row's pose scores) show as '—'.
    """
    from rich import box

    table = Table(
        title=title, title_justify="left", caption=_TABLE_CAPTION, caption_justify="left",
        box=box.SIMPLE_HEAD, pad_edge=False, show_edge=False,
    )  # fmt: skip
    table.add_column("speaker", no_wrap=True)
    for _, label in _TABLE_COLUMNS:
        table.add_column(label, justify="right", no_wrap=True)
    for name, s in rows.items():
        table.add_row(name, *(_fmt(s.get(key)) for key, _ in _TABLE_COLUMNS))
        for which in _BASELINE_ROWS:
            b = (baselines or {}).get(name, {}).get(which)
            if b is not None:
                cells = (_fmt(b.get(key)) for key, _ in _TABLE_COLUMNS)
                table.add_row(f"  {which}", *cells, style="dim")
    return table


# ---------------------------------------------------------------------------------- commands


@app.command()
def demo(
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out", help="Folder to write the agent, scores and pictures to.", rich_help_panel=_OUT
        ),
    ] = Path("personalize-demo"),
    iterations: Annotated[
        int | None,
        typer.Option(
            help="Training iterations per new speaker (default: the strategy's, 600).",
            min=1,
            rich_help_panel=_TRAIN,
        ),
    ] = None,
    pretrain_iterations: Annotated[
        int,
        typer.Option(
            help="Iterations to pretrain the source model (when not cached).",
            min=1,
            rich_help_panel=_TRAIN,
        ),
    ] = _demo.PRETRAIN_ITERATIONS,
    strategy: Annotated[
        str | None,
        typer.Option(
            help="Strategy to learn speakers with (default: the best available of "
            "cdiffgan, replay, finetune).",
            rich_help_panel=_TRAIN,
        ),
    ] = None,
    minutes: Annotated[
        float,
        typer.Option(help="Minutes of data per new speaker.", rich_help_panel=_TRAIN),
    ] = 2.0,
    seed: Annotated[
        int,
        typer.Option(help="Seed of the corpus, the subsets and training.", rich_help_panel=_TRAIN),
    ] = 0,
    cache: Annotated[
        bool,
        typer.Option(
            "--cache/--no-cache",
            help="Reuse the pretrained source model cached "
            "under $PERSONALIZE_CACHE (default ~/.cache/personalize).",
            rich_help_panel=_TRAIN,
        ),
    ] = True,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite", help="Replace an earlier demo in the --out folder.", rich_help_panel=_OUT
        ),
    ] = False,
) -> None:
    """Run the main job on the embedded synthetic corpus.

    Pretrains (or loads from the cache) a source model, learns the 4 target speakers one after
    another from 2 minutes each, prints per-speaker PCK/FID after every step, and writes the
    agent, scores.json (the R matrices), an animation and hand heat maps to --out.
    """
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
        progress=bool(_bar("demo")),
    )


@app.command()
def synth(
    out_dir: Annotated[
        Path, typer.Argument(metavar="OUT_DIR", help="Folder to write the corpus to.")
    ],
    seed: Annotated[int, typer.Option(help="Corpus seed (same seed, same data).")] = 0,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace a non-empty OUT_DIR.")
    ] = False,
    source_minutes: Annotated[
        float, typer.Option(help="Training minutes of the source speaker.", rich_help_panel="Size")
    ] = 20.0,
    target_minutes: Annotated[
        float,
        typer.Option(help="Training minutes of each target speaker.", rich_help_panel="Size"),
    ] = 12.0,
    test_minutes: Annotated[
        float,
        typer.Option(help="Held-out test minutes of every speaker.", rich_help_panel="Size"),
    ] = 2.5,
    targets: Annotated[
        int, typer.Option(help="Number of target speakers.", min=1, rich_help_panel="Size")
    ] = 4,
    clip_seconds: Annotated[
        float,
        typer.Option(help="Approximate length of each clip, seconds.", rich_help_panel="Size"),
    ] = 30.0,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the written corpus.json summary as JSON.")
    ] = False,
) -> None:
    """Write the synthetic corpus as speaker folders: `SPEAKER/{train,test}/clip_NNN.wav+npz`."""
    from personalize import synthetic

    target = Path(out_dir)
    if target.exists() and (not target.is_dir() or any(target.iterdir())) and not overwrite:
        raise DataError(
            f"{str(target)!r} already exists and is not empty; choose another folder or pass "
            "--overwrite"
        )
    with _spinner(f"synthesizing the corpus (seed {seed})", not as_json):
        corpus = synthetic.make_corpus(
            seed,
            source_minutes=source_minutes,
            target_minutes=target_minutes,
            test_minutes=test_minutes,
            num_targets=targets,
            clip_seconds=clip_seconds,
        )
    with _spinner(f"writing {target}", not as_json):
        synthetic.write_corpus(corpus, target, overwrite=overwrite)
    meta = json.loads((target / "corpus.json").read_text())
    if as_json:
        _print_json({"path": str(target), **meta})
        return
    table = Table(title=f"wrote {target}", title_justify="left")
    for col in ("speaker", "role", "train", "test"):
        table.add_column(col, justify="left" if col in ("speaker", "role") else "right")
    for name, info in meta["speakers"].items():
        table.add_row(
            name,
            info["role"],
            f"{info['train']['seconds'] / 60:.1f} min ({info['train']['clips']} clips)",
            f"{info['test']['seconds'] / 60:.1f} min ({info['test']['clips']} clips)",
        )
    out.print(table)


@app.command()
def pretrain(
    agent_dir: Annotated[
        Path, typer.Argument(metavar="AGENT_DIR", help="Folder to create the agent in.")
    ],
    data: Annotated[
        Path,
        typer.Option(
            help="A data folder (SPEAKER/train, SPEAKER/test) or a PATS root.",
            rich_help_panel=_DATA,
        ),
    ],
    speaker: Annotated[
        list[str],
        typer.Option(
            help="Source speaker(s) to pretrain on; repeat for several.", rich_help_panel=_DATA
        ),
    ],
    preset: Annotated[
        str,
        typer.Option(help="Model size preset: cpu (default) or paper.", rich_help_panel=_TRAIN),
    ] = "cpu",
    iterations: Annotated[
        int | None,
        typer.Option(
            help="Training iterations (default: the preset's schedule).",
            min=1,
            rich_help_panel=_TRAIN,
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option(help="Seed of initialization and sampling.", rich_help_panel=_TRAIN)
    ] = 0,
    device: Annotated[
        str | None,
        typer.Option(
            help="Torch device (default: CUDA when present, else CPU).", rich_help_panel=_TRAIN
        ),
    ] = None,
    license: Annotated[
        str,
        typer.Option(
            help="License / consent note recorded for the source speakers.", rich_help_panel=_DATA
        ),
    ] = "",
    keep_inputs_minutes: Annotated[
        float,
        typer.Option(
            help="Minutes of each source speaker's audio features to keep (never poses), so "
            "that cdiffgan rehearses the source speakers too (all of them when a speaker has "
            "less; 0: keep nothing, the published protocol).",
            min=0.0,
            rich_help_panel=_TRAIN,
        ),
    ] = 2.0,  # agent.SOURCE_KEEP_INPUTS_MINUTES (not imported: --help stays light)
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the result as JSON.", rich_help_panel=_OUT)
    ] = False,
) -> None:
    """Pretrain a source model on high-resource speakers and save it as a new agent.

    Trains on `DATA/SPEAKER/train` and scores on `DATA/SPEAKER/test` when it exists.
    """
    from personalize.agent import Agent

    if (agent_dir / "manifest.json").exists():
        raise ConfigError(
            f"{str(agent_dir)!r} already holds an agent; choose a new folder (or add speakers "
            "to it with `personalize add-speaker`)"
        )
    if agent_dir.exists() and not agent_dir.is_dir():
        raise ConfigError(f"{str(agent_dir)!r} is a file; choose a folder for the agent")
    with _spinner("loading data", not as_json):
        train = [_load_data(data, name, "train") for name in speaker]
        tests = [_test_data(data, name, note=not as_json) for name in speaker]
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
        progress=_bar(f"pretraining on {', '.join(speaker)}", not as_json),
        license=license,
        keep_inputs_minutes=keep_inputs_minutes,
    )
    agent.save(agent_dir)
    result = agent.pretrain_result
    baselines = {}
    if validation:
        from personalize.baselines import baseline_scores

        with _spinner("scoring the baselines", not as_json):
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
        _print_json(summary)
        return
    out.print(
        f"pretrained {', '.join(speaker)} ({preset}, {result.iterations} iterations, "
        f"{result.seconds:.0f} s) → {agent_dir} (version {agent.version})",
        markup=False,
    )
    if result.validation:
        out.print(
            _scores_table(
                "held-out scores",
                {
                    "model": result.validation,
                    "mean pose (baseline)": result.baseline,
                },
                {"model": baselines},
            )
        )


@app.command("add-speaker")
def add_speaker(
    agent_dir: AgentDir,
    name: Annotated[str, typer.Argument(metavar="NAME", help="The new speaker's name.")],
    data: Annotated[
        Path,
        typer.Option(
            help="A folder of clip pairs, a speaker folder with train/, a data folder "
            "holding NAME/train, or a PATS root.",
            rich_help_panel=_DATA,
        ),
    ],
    strategy: Annotated[
        str,
        typer.Option(
            help="Learning strategy (see `personalize strategies`).", rich_help_panel=_TRAIN
        ),
    ] = "cdiffgan",
    minutes: Annotated[
        float,
        typer.Option(
            help="Minutes of data to learn from (a random subset); 0 uses all.",
            rich_help_panel=_DATA,
        ),
    ] = 2.0,
    iterations: Annotated[
        int | None,
        typer.Option(
            help="Training iterations (default: the strategy's).", min=1, rich_help_panel=_TRAIN
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option(help="Seed of the subset and of training.", rich_help_panel=_TRAIN)
    ] = 0,
    settings: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="A strategy setting, e.g. --set adapted_block=decoder.2; repeatable.",
            rich_help_panel=_TRAIN,
        ),
    ] = None,
    replace: Annotated[
        bool,
        typer.Option(
            "--replace",
            help="Learn again a speaker the agent already knows.",
            rich_help_panel=_TRAIN,
        ),
    ] = False,
    license: Annotated[
        str,
        typer.Option(help="License / consent note for the speaker's data.", rich_help_panel=_DATA),
    ] = "",
    wait: Annotated[
        float,
        typer.Option(
            help="Seconds to wait for another process holding the agent.", rich_help_panel=_STORE
        ),
    ] = 600.0,
    as_json: Annotated[
        bool,
        typer.Option("--json", help="Print the learning report as JSON.", rich_help_panel=_OUT),
    ] = False,
) -> None:
    """Teach the agent a new speaker from a few minutes of paired audio and poses.

    The agent's lock is held from loading to committing: a second add-speaker on the same
    agent waits, then adds its speaker to the new version. A failure or kill leaves the agent
    as it was.
    """
    import strategies
    from personalize.registry import validate_speaker_name

    validate_speaker_name(name)
    config = _parse_settings(settings)
    config["seed"] = seed
    if iterations is not None:
        config["iterations"] = iterations
    strategies.make_strategy(strategy, **config)  # fail fast on a bad name or setting
    with _locked(agent_dir, wait, quiet=as_json):
        agent = _load(agent_dir)
        if name in agent.registry and not replace:
            raise ConfigError(
                f"speaker {name!r} already exists in {str(agent_dir)!r}; pass --replace to "
                "learn it again"
            )
        with _spinner("loading data", not as_json):
            exp = _take_minutes(_load_data(data, name, "train"), minutes, seed)
        if not as_json:
            err.print(
                f"learning {name!r} from {exp.duration:.0f} s with {strategy} "
                f"(agent version {agent.version})",
                markup=False,
            )
        report = agent.learn_speaker(
            name,
            exp,
            strategy,
            replace=replace,
            license=license,
            progress=_bar(f"learning {name} ({strategy})", not as_json),
            **config,
        )
    if as_json:
        _print_json(report.to_dict())
        return
    out.print(
        f"learned {name!r} with {strategy}: {report.iterations} iterations in "
        f"{report.seconds:.0f} s → version {report.version}",
        markup=False,
    )
    if report.metrics:
        out.print(
            _scores_table(
                "held-out slice of the new data", {name: report.metrics}, {name: report.baselines}
            )
        )
    out.print(f"memory kept for all speakers: {_bytes(report.memory_bytes)}", markup=False)


@app.command("add-speakers")
def add_speakers(
    agent_dir: AgentDir,
    data: Annotated[
        Path,
        typer.Option(
            help="A data folder holding one SPEAKER/train folder per new speaker.",
            rich_help_panel=_DATA,
        ),
    ],
    workers: Annotated[
        int,
        typer.Option(
            help="Worker processes learning speakers at once.", min=1, rich_help_panel=_TRAIN
        ),
    ] = 1,
    speakers_: Annotated[
        str | None,
        typer.Option(
            "--speakers",
            help="Comma-separated speakers to learn (default: every folder in --data).",
            rich_help_panel=_DATA,
        ),
    ] = None,
    minutes: Annotated[
        float,
        typer.Option(help="Minutes of data per speaker; 0 uses all.", rich_help_panel=_DATA),
    ] = 2.0,
    iterations: Annotated[
        int | None,
        typer.Option(
            help="Training iterations (default: the adapter's).", min=1, rich_help_panel=_TRAIN
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option(help="Seed of the subsets and of training.", rich_help_panel=_TRAIN)
    ] = 0,
    packs: Annotated[
        Path | None,
        typer.Option(help="Also keep the speaker packs in this folder.", rich_help_panel=_OUT),
    ] = None,
    license: Annotated[
        str,
        typer.Option(
            help="License / consent note for every speaker's data.", rich_help_panel=_DATA
        ),
    ] = "",
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the new records as JSON.", rich_help_panel=_OUT)
    ] = False,
) -> None:
    """Learn many speakers at once as adapters, in parallel, then merge them all or none.

    Each speaker is learned from the agent's frozen base into its own pack by one of WORKERS
    processes; the packs are merged under the agent's lock as one new version. A failure in any
    speaker leaves the agent unchanged.
    """
    from personalize import packs as _packs
    from personalize.data.speaker_dir import list_speakers

    if minutes < 0 or not math.isfinite(minutes):
        raise ConfigError(f"--minutes must be 0 (all data) or positive, got {minutes}")
    if not data.is_dir():
        raise DataError(f"data folder {str(data)!r} does not exist")
    from personalize.storage import read_manifest

    names = _names(speakers_, "--speakers") or list_speakers(data)
    known = read_manifest(agent_dir).current.registry.names()  # no weights loaded
    taken = [n for n in names if n in known]
    if taken:
        raise ConfigError(f"the agent already knows {', '.join(taken)}; nothing was learned")
    settings: dict[str, Any] = {"seed": seed}
    if iterations is not None:
        settings["iterations"] = iterations
    if not as_json:
        err.print(f"learning {len(names)} speakers with {workers} worker(s)…", markup=False)
    with _spinner("learning adapters", not as_json):
        records = _packs.add_speakers(
            agent_dir, data, workers=workers, packs_dir=packs, speakers=names,
            minutes=minutes or None, license=license, **settings,
        )  # fmt: skip
    if as_json:
        _print_json([r.model_dump(mode="json") for r in records])
        return
    rows = {r.name: r.metrics for r in records}
    out.print(_scores_table(f"learned {len(records)} speakers (held-out slices)", rows))


@app.command("export-speaker")
def export_speaker(
    agent_dir: AgentDir,
    name: Annotated[str, typer.Argument(metavar="NAME", help="An adapter speaker.")],
    pack: Annotated[
        Path, typer.Argument(metavar="PACK", help="The .safetensors pack file to write.")
    ],
) -> None:
    """Write an adapter speaker as a portable pack (weights + JSON card)."""
    agent = _load(agent_dir)
    path = agent.export_speaker(name, pack)
    out.print(f"wrote {str(path)!r} ({_bytes(path.stat().st_size)})", markup=False)


@app.command("import-speaker")
def import_speaker(
    agent_dir: AgentDir,
    packs_: Annotated[
        list[Path], typer.Argument(metavar="PACK...", help="Pack files made for this base.")
    ],
    name: Annotated[
        str | None,
        typer.Option(help="Rename the speaker (one pack only).", rich_help_panel=_STORE),
    ] = None,
    wait: Annotated[
        float,
        typer.Option(
            help="Seconds to wait for another process holding the agent.", rich_help_panel=_STORE
        ),
    ] = 600.0,
) -> None:
    """Add the speakers of packs exported from an agent with the same base: all or none."""
    if name is not None and len(packs_) != 1:
        raise ConfigError("--name renames one speaker; give exactly one pack with it")
    with _locked(agent_dir, wait):
        agent = _load(agent_dir)
        if name is not None:
            records = [agent.import_speaker(packs_[0], name=name)]
        else:
            records = agent.import_speakers(packs_)
    out.print(
        f"imported {', '.join(r.name for r in records)} → version {agent.version}", markup=False
    )


@app.command()
def speakers(
    agent_dir: AgentDir,
    as_json: Annotated[bool, typer.Option("--json", help="Print the registry as JSON.")] = False,
) -> None:
    """List the speakers an agent knows, in learning order."""
    agent = _load(agent_dir)
    if as_json:
        _print_json(agent.describe())
        return
    table = Table(
        title=f"{agent_dir} — version {agent.version}, preset {agent.model.config.preset}",
        title_justify="left",
    )
    for col in ("speaker", "strategy", "data", "PCK ↑", "FID ↓", "kept", "learned"):
        table.add_column(col, justify="right" if col in ("data", "PCK ↑", "FID ↓") else "left")
    for s in agent.speakers:
        kept = (
            "nothing"
            if s.memory_kind == "nothing"
            else (f"{s.memory_kind} ({_bytes(s.memory_bytes)})")
        )
        table.add_row(
            s.name,
            s.strategy,
            f"{s.data_seconds / 60:.1f} min",
            _fmt(s.metrics.get("pck")),
            _fmt(s.metrics.get("fid")),
            kept,
            s.learned_at[:19].replace("T", " "),
        )
    out.print(table)


@app.command()
def generate(
    agent_dir: AgentDir,
    speaker: Annotated[str, typer.Option(help="A speaker the agent knows.")],
    audio: Annotated[Path, typer.Option(help="Speech audio file (.wav, .flac, .mp3, .ogg).")],
    out_file: Annotated[
        Path,
        typer.Option(
            "--out",
            help="The .npz to write: poses (T, 52, 2) float32, fps 15.",
            rich_help_panel=_OUT,
        ),
    ],
    render_file: Annotated[
        Path | None,
        typer.Option(
            "--render", help="Also render an animation (.gif or .mp4).", rich_help_panel=_OUT
        ),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print what was written as JSON.", rich_help_panel=_OUT)
    ] = False,
) -> None:
    """Generate a speaker's gestures for a speech audio file."""
    import numpy as np

    from personalize.data.poses import FPS
    from personalize.storage import atomic_write

    if out_file.suffix.lower() != ".npz":
        raise ConfigError(f"--out must end in .npz, got {str(out_file)!r}")
    agent = _load(agent_dir)
    agent.registry.get(speaker)  # unknown speaker: fail before reading the audio
    if not audio.is_file():
        raise DataError(f"audio file {str(audio)!r} does not exist")
    with _spinner("generating", not as_json):
        poses = agent.generate(audio, speaker=speaker).astype(np.float32)
    import io

    buffer = io.BytesIO()
    np.savez(buffer, poses=poses, fps=np.int64(FPS), speaker=np.str_(speaker))
    atomic_write(out_file, buffer.getvalue())
    result = {
        "out": str(out_file),
        "frames": int(len(poses)),
        "seconds": len(poses) / FPS,
        "fps": FPS,
        "speaker": speaker,
    }
    if render_file is not None:
        from personalize.render import render_animation

        with _spinner(f"rendering {render_file}", not as_json):
            render_animation(poses, render_file, title=f"{speaker} — {audio.name}")
        result["render"] = str(render_file)
    if as_json:
        _print_json(result)
        return
    out.print(
        f"wrote {out_file}: {len(poses)} frames ({len(poses) / FPS:.1f} s at {FPS} fps) "
        f"for {speaker!r}",
        markup=False,
    )
    if render_file is not None:
        out.print(f"rendered {render_file}", markup=False)


@app.command()
def render(
    poses_file: Annotated[
        Path, typer.Argument(metavar="POSES", help="Poses: .npz (key poses) or .npy.")
    ],
    out_file: Annotated[
        Path, typer.Argument(metavar="OUT", help="Animation to write: .gif or .mp4.")
    ],
    truth: Annotated[
        Path | None, typer.Option(help="True poses to draw alongside (.npz or .npy).")
    ] = None,
    title: Annotated[str | None, typer.Option(help="Text above the animation.")] = None,
    size: Annotated[int, typer.Option(help="Side of each panel in pixels.", min=64)] = 320,
) -> None:
    """Render poses as a skeleton animation, optionally next to the truth."""
    from personalize.data.poses import FPS
    from personalize.data.speaker_dir import load_poses_file
    from personalize.render import render_animation

    poses = load_poses_file(poses_file)
    real = load_poses_file(truth) if truth is not None else None
    if real is not None and len(real) != len(poses):
        n = min(len(real), len(poses))
        err.print(
            f"note: poses have {len(poses)} frames and the truth {len(real)}; rendering "
            f"the first {n}",
            markup=False,
        )
        poses, real = poses[:n], real[:n]
    with _spinner(f"rendering {len(poses)} frames"):
        render_animation(poses, out_file, truth=real, title=title, size=size)
    out.print(f"wrote {out_file}: {len(poses)} frames ({len(poses) / FPS:.1f} s)", markup=False)


@app.command()
def evaluate(
    agent_dir: AgentDir,
    data: Annotated[
        Path,
        typer.Option(
            help="A data folder (SPEAKER/test), a PATS root, or with --speaker "
            "a folder of clip pairs.",
            rich_help_panel=_DATA,
        ),
    ],
    speaker: Annotated[
        str | None,
        typer.Option(
            help="Evaluate only this speaker (default: every known speaker "
            "with test data in --data).",
            rich_help_panel=_DATA,
        ),
    ] = None,
    baselines: Annotated[
        bool,
        typer.Option(
            "--baselines/--no-baselines",
            help="Also score the median, retrieval and source baselines of each speaker; they "
            "need its train split in --data (SPEAKER/train, or a PATS root).",
            rich_help_panel=_OUT,
        ),
    ] = True,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the scores as JSON.", rich_help_panel=_OUT)
    ] = False,
) -> None:
    """Score the agent on held-out test data, beside the trivial baselines.

    Scores: PCK, L1, FID, W1 speed/acceleration, beat consistency (BC), diversity ratio and
    the grounding gaps. Under each speaker: its `median` pose and `retrieval` baselines (from
    all of its train split in --data), the unadapted `source` model, and the BC of the real
    poses (`truth`).
    """
    from personalize.data.speaker_dir import list_speakers

    agent = _load(agent_dir)
    known = agent.registry.names()
    with _spinner("loading test data", not as_json):
        if speaker is not None:
            agent.registry.get(speaker)
            tests = {speaker: _load_data(data, speaker, "test")}
        else:
            in_data = list_speakers(data)
            found = {n: _test_data(data, n) for n in known if n in in_data}
            tests = {n: exp for n, exp in found.items() if exp is not None}
            if not tests:
                raise DataError(
                    f"{str(data)!r} holds no test data of the agent's speakers "
                    f"({', '.join(known)}); it has {', '.join(in_data) or 'no speaker folders'}"
                )
    scores: dict[str, dict[str, float]] = {}
    table: dict[str, dict[str, dict[str, float]]] = {}
    for name, exp in tests.items():
        train = _train_data(data, name, note=not as_json) if baselines else None
        with _spinner(f"evaluating {name}", not as_json):
            if train is not None:
                try:
                    rows = agent.evaluate(exp, speaker=name, baselines=train)
                except DataError as error:  # e.g. no 64-frame window in the train split
                    if not as_json:
                        err.print(f"note: no baselines for {name!r}: {error}", markup=False)
                else:
                    scores[name] = rows.pop("model")
                    table[name] = rows
                    continue
            scores[name] = agent.evaluate(exp, speaker=name)
    if as_json:
        result = {"agent": str(agent_dir), "version": agent.version, "scores": scores}
        if baselines:
            result["baselines"] = table
        _print_json(result)
        return
    title = f"{agent_dir} — version {agent.version}, test data {data}"
    out.print(_scores_table(title, scores, table))


def _names(value: str | None, what: str) -> list[str] | None:
    """A comma-separated list option → names (None when not given)."""
    if value is None:
        return None
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise ConfigError(f"{what} is empty; give comma-separated names")
    return names


@app.command()
def benchmark(
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Folder for the run (a rerun with the same options resumes).",
            rich_help_panel=_OUT,
        ),
    ],
    data: Annotated[
        Path | None,
        typer.Option(
            help="A PATS root or a speaker-folder data dir (default: the synthetic corpus).",
            rich_help_panel=_DATA,
        ),
    ] = None,
    strategies_: Annotated[
        str | None,
        typer.Option(
            "--strategies",
            help="Comma-separated strategies (default: all built-in).",
            rich_help_panel=_TRAIN,
        ),
    ] = None,
    minutes: Annotated[
        float,
        typer.Option(
            help="Minutes of data per new speaker (2 or 10 published).", rich_help_panel=_DATA
        ),
    ] = 2.0,
    seeds: Annotated[
        int,
        typer.Option(
            help="Number of seeds (different low-resource subsets).", min=1, rich_help_panel=_TRAIN
        ),
    ] = 3,
    seed: Annotated[
        int,
        typer.Option(help="First seed; the run uses SEED .. SEED+SEEDS-1.", rich_help_panel=_TRAIN),
    ] = 0,
    iterations: Annotated[
        int | None,
        typer.Option(
            help="Iterations per experience (default: each strategy's).",
            min=1,
            rich_help_panel=_TRAIN,
        ),
    ] = None,
    pretrain_iterations: Annotated[
        int | None,
        typer.Option(
            help="Source-model iterations (default: the preset's).", min=1, rich_help_panel=_TRAIN
        ),
    ] = None,
    preset: Annotated[str, typer.Option(help="Model size preset.", rich_help_panel=_TRAIN)] = "cpu",
    source: Annotated[
        str | None,
        typer.Option(
            help="Source speaker (required for a speaker-folder data dir).", rich_help_panel=_DATA
        ),
    ] = None,
    targets: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated new speakers, in learning order.", rich_help_panel=_DATA
        ),
    ] = None,
    holdout: Annotated[
        float,
        typer.Option(
            help="Fraction of each subset kept out of training (0: train on all of it).",
            rich_help_panel=_TRAIN,
        ),
    ] = 0.0,
    finished_only: Annotated[
        bool,
        typer.Option(
            "--finished-only",
            help="Train nothing: report the cells of --out that are already finished.",
            rich_help_panel=_OUT,
        ),
    ] = False,
    workers: Annotated[
        int,
        typer.Option(
            help="Cells run at once, in separate processes sharing the CPU threads.",
            min=1,
            rich_help_panel=_TRAIN,
        ),
    ] = 1,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the summary as JSON.", rich_help_panel=_OUT)
    ] = False,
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
        "targets": _names(targets, "--targets"),
        "holdout": holdout,
    }
    chosen = _names(strategies_, "--strategies")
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
        progress=bool(_bar("benchmark", not as_json)) and not finished_only,
        finished_only=finished_only,
        workers=workers,
    )
    summary = summarize(result)
    if as_json:
        _print_json({"out": str(out_dir), "summary": summary, "seconds": result["seconds"]})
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
            _fmt(mean["final_pck"]),
            _fmt(mean["final_fid"]),
            _fmt(mean["forget_pck"]),
            _fmt(mean["forget_fid"]),
            f"{mean['seconds']:.0f} s",
        )
    out.print(table)
    out.print(f"report: {out_dir / 'report.md'}", markup=False, soft_wrap=True)


@app.command("strategies")
def list_strategies(
    as_json: Annotated[bool, typer.Option("--json", help="Print the list as JSON.")] = False,
) -> None:
    """List the registered learning strategies and what each keeps of old speakers."""
    import strategies as registry

    rows = [
        {"name": name, "keeps": cls.keeps, "summary": cls.summary or (cls.__doc__ or "").strip()}
        for name, cls in sorted(registry.available().items())
    ]
    if as_json:
        _print_json(rows)
        return
    table = Table(title="strategies", title_justify="left")
    for col in ("name", "keeps of old speakers", "summary"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["name"], r["keeps"], r["summary"])
    out.print(table)


@app.command()
def forget(
    agent_dir: AgentDir,
    name: Annotated[str, typer.Argument(metavar="NAME", help="The speaker to remove.")],
    wait: Annotated[
        float,
        typer.Option(
            help="Seconds to wait for another process holding the agent.", rich_help_panel=_STORE
        ),
    ] = 600.0,
) -> None:
    """Remove a speaker: its registry entry, kept data and style row (a new version).

    Earlier versions still hold the speaker until they are deleted; see docs/cli.md.
    """
    with _locked(agent_dir, wait):
        agent = _load(agent_dir)
        agent.forget_speaker(name)
    out.print(
        f"forgot {name!r} → version {agent.version}; speakers: "
        f"{', '.join(agent.registry.names()) or 'none'}",
        markup=False,
    )


@app.command()
def history(
    agent_dir: AgentDir,
    as_json: Annotated[bool, typer.Option("--json", help="Print the versions as JSON.")] = False,
) -> None:
    """List the agent's versions: number, time, action and speakers."""
    agent = _load(agent_dir)
    if as_json:
        _print_json(agent.history)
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


@app.command()
def rollback(
    agent_dir: AgentDir,
    version: Annotated[
        int, typer.Argument(metavar="VERSION", help="The version to make current again.")
    ],
    wait: Annotated[
        float,
        typer.Option(
            help="Seconds to wait for another process holding the agent.", rich_help_panel=_STORE
        ),
    ] = 600.0,
) -> None:
    """Make an earlier version current again (recorded as a new version)."""
    with _locked(agent_dir, wait):
        agent = _load(agent_dir)
        agent.rollback(version)
    out.print(
        f"rolled back to version {version} → version {agent.version}; speakers: "
        f"{', '.join(agent.registry.names()) or 'none'}",
        markup=False,
    )


def main() -> None:
    """Console-script entry point (``personalize``)."""
    app(prog_name="personalize")


if __name__ == "__main__":
    main()
