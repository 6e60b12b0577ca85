"""Adapter-pack commands: add-speakers (learn many in parallel), export-speaker, import-speaker.

A pack is one adapter speaker as a portable file (:mod:`personalize.packs`); learning many of
them at once is :mod:`personalize.parallel`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from personalize.cli.inputs import load_agent, locked
from personalize.cli.options import (
    DATA,
    OUTPUT,
    STORAGE,
    TRAINING,
    AgentDir,
    Wait,
    check_minutes,
    iterations_option,
    json_flag,
    license_option,
    seed_option,
    split_names,
)
from personalize.cli.output import err, human_bytes, out, print_json, scores_table, spinner
from personalize.errors import ConfigError, DataError


def add_speakers(
    agent_dir: AgentDir,
    data: Annotated[
        Path,
        typer.Option(
            help="A data folder holding one SPEAKER/train folder per new speaker.",
            rich_help_panel=DATA,
        ),
    ],
    workers: Annotated[
        int,
        typer.Option(
            help="Worker processes learning speakers at once.", min=1, rich_help_panel=TRAINING
        ),
    ] = 1,
    speakers_: Annotated[
        str | None,
        typer.Option(
            "--speakers",
            help="Comma-separated speakers to learn (default: every folder in --data).",
            rich_help_panel=DATA,
        ),
    ] = None,
    minutes: Annotated[
        float,
        typer.Option(help="Minutes of data per speaker; 0 uses all.", rich_help_panel=DATA),
    ] = 2.0,
    iterations: Annotated[
        int | None, iterations_option("Training iterations (default: the adapter's).")
    ] = None,
    seed: Annotated[int, seed_option("Seed of the subsets and of training.")] = 0,
    packs: Annotated[
        Path | None,
        typer.Option(help="Also keep the speaker packs in this folder.", rich_help_panel=OUTPUT),
    ] = None,
    license: Annotated[
        str, license_option("License / consent note for every speaker's data.")
    ] = "",
    as_json: Annotated[bool, json_flag("the new records")] = False,
) -> None:
    """Learn many speakers at once as adapters, in parallel, then merge them all or none.

    Each speaker is learned from the agent's frozen base into its own pack by one of WORKERS
    processes; the packs are merged under the agent's lock as one new version. A failure in any
    speaker leaves the agent unchanged.
    """
    from personalize import parallel, strategies
    from personalize.data.speaker_dir import list_speakers
    from personalize.storage import read_manifest

    settings: dict[str, Any] = {"seed": seed}
    if iterations is not None:
        settings["iterations"] = iterations
    strategies.make_strategy("adapter", **settings)  # settings first: before any data is read
    check_minutes(minutes)
    if not data.is_dir():
        raise DataError(f"data folder {str(data)!r} does not exist")
    names = split_names(speakers_, "--speakers") or list_speakers(data)
    known = read_manifest(agent_dir).current.registry.names()  # no weights loaded
    taken = [n for n in names if n in known]
    if taken:
        raise ConfigError(f"the agent already knows {', '.join(taken)}; nothing was learned")
    if not as_json:
        err.print(f"learning {len(names)} speakers with {workers} worker(s)…", markup=False)
    with spinner("learning adapters", not as_json):
        records = parallel.add_speakers(
            agent_dir, data, workers=workers, packs_dir=packs, speakers=names,
            minutes=minutes or None, license=license, **settings,
        )  # fmt: skip
    if as_json:
        print_json([r.model_dump(mode="json") for r in records])
        return
    rows = {r.name: r.metrics for r in records}
    out.print(scores_table(f"learned {len(records)} speakers (held-out slices)", rows))


def export_speaker(
    agent_dir: AgentDir,
    name: Annotated[str, typer.Argument(metavar="NAME", help="An adapter speaker.")],
    pack: Annotated[
        Path, typer.Argument(metavar="PACK", help="The .safetensors pack file to write.")
    ],
) -> None:
    """Write an adapter speaker as a portable pack (weights + JSON card)."""
    agent = load_agent(agent_dir)
    path = agent.export_speaker(name, pack)
    out.print(f"wrote {str(path)!r} ({human_bytes(path.stat().st_size)})", markup=False)


def import_speaker(
    agent_dir: AgentDir,
    packs_: Annotated[
        list[Path], typer.Argument(metavar="PACK...", help="Pack files made for this base.")
    ],
    name: Annotated[
        str | None,
        typer.Option(help="Rename the speaker (one pack only).", rich_help_panel=STORAGE),
    ] = None,
    wait: Wait = 600.0,
) -> None:
    """Add the speakers of packs exported from an agent with the same base: all or none."""
    if name is not None and len(packs_) != 1:
        raise ConfigError("--name renames one speaker; give exactly one pack with it")
    with locked(agent_dir, wait):
        agent = load_agent(agent_dir)
        if name is not None:
            records = [agent.import_speaker(packs_[0], name=name)]
        else:
            records = agent.import_speakers(packs_)
    out.print(
        f"imported {', '.join(r.name for r in records)} → version {agent.version}", markup=False
    )
