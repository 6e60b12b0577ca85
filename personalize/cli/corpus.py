"""Data tools: ``synth`` writes the synthetic corpus as speaker folders (what ``--data`` reads)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from personalize.cli.options import SIZE, json_flag, seed_option
from personalize.cli.output import out, print_json, spinner
from personalize.errors import DataError


def synth(
    out_dir: Annotated[
        Path, typer.Argument(metavar="OUT_DIR", help="Folder to write the corpus to.")
    ],
    seed: Annotated[int, seed_option("Corpus seed (same seed, same data).", panel=None)] = 0,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace a non-empty OUT_DIR.")
    ] = False,
    source_minutes: Annotated[
        float, typer.Option(help="Training minutes of the source speaker.", rich_help_panel=SIZE)
    ] = 20.0,
    target_minutes: Annotated[
        float,
        typer.Option(help="Training minutes of each target speaker.", rich_help_panel=SIZE),
    ] = 12.0,
    test_minutes: Annotated[
        float,
        typer.Option(help="Held-out test minutes of every speaker.", rich_help_panel=SIZE),
    ] = 2.5,
    targets: Annotated[
        int, typer.Option(help="Number of target speakers.", min=1, rich_help_panel=SIZE)
    ] = 4,
    clip_seconds: Annotated[
        float,
        typer.Option(help="Approximate length of each clip, seconds.", rich_help_panel=SIZE),
    ] = 30.0,
    as_json: Annotated[bool, json_flag("the written corpus.json summary", panel=None)] = False,
) -> None:
    """Write the synthetic corpus as speaker folders: `SPEAKER/{train,test}/clip_NNN.wav+npz`."""
    from personalize import synthetic

    target = Path(out_dir)
    if target.exists() and (not target.is_dir() or any(target.iterdir())) and not overwrite:
        raise DataError(
            f"{str(target)!r} already exists and is not empty; choose another folder or pass "
            "--overwrite"
        )
    with spinner(f"synthesizing the corpus (seed {seed})", not as_json):
        corpus = synthetic.make_corpus(
            seed,
            source_minutes=source_minutes,
            target_minutes=target_minutes,
            test_minutes=test_minutes,
            num_targets=targets,
            clip_seconds=clip_seconds,
        )
    with spinner(f"writing {target}", not as_json):
        synthetic.write_corpus(corpus, target, overwrite=overwrite)
    meta = json.loads((target / "corpus.json").read_text())
    if as_json:
        print_json({"path": str(target), **meta})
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
