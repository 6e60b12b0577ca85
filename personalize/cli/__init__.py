"""The ``personalize`` command line (SPEC 9): create agents, add speakers, generate, evaluate.

Every command has ``--help``. A user mistake (a :class:`~personalize.errors.PersonalizeError`,
a missing file) prints one ``error: ...`` line on stderr and exits with code 1; an interrupt
prints ``interrupted; the agent is unchanged`` and exits with 130. Commands that change an
agent hold its lock from loading to committing, so concurrent invocations queue up instead of
losing an update.

The commands are a thin shell over the Python API; this package holds one module per group:

- :mod:`~personalize.cli.core`: the typer app, the root options, errors as exit codes;
- :mod:`~personalize.cli.options`: options and arguments several commands share;
- :mod:`~personalize.cli.output`: JSON, tables, spinners and notes;
- :mod:`~personalize.cli.inputs`: the agent directory (loaded or locked) and ``--data``;
- :mod:`~personalize.cli.agents`: pretrain, add-speaker, speakers, history, forget, rollback,
  strategies;
- :mod:`~personalize.cli.packs`: add-speakers, export-speaker, import-speaker;
- :mod:`~personalize.cli.generation`: generate, render, evaluate;
- :mod:`~personalize.cli.experiments`: demo, benchmark;
- :mod:`~personalize.cli.serve`: serve (the live-avatar server of the ``serve`` extra);
- :mod:`~personalize.cli.corpus`: synth;
- :mod:`~personalize.cli.video`: extract (and the video/format helpers of add-speaker,
  generate and render).

To add a command, write its function in the module of its group and register it below.
"""

from __future__ import annotations

from personalize.cli.agents import (
    add_speaker,
    forget,
    gc,
    history,
    list_strategies,
    pretrain,
    rollback,
    speakers,
)
from personalize.cli.core import EXIT_ERROR, EXIT_INTERRUPTED, INTERRUPTED, app
from personalize.cli.corpus import synth
from personalize.cli.experiments import benchmark, demo
from personalize.cli.generation import evaluate, generate, render
from personalize.cli.packs import add_speakers, export_speaker, import_speaker
from personalize.cli.serve import serve
from personalize.cli.video import extract

# The commands, in the order `personalize --help` lists them.
app.command()(demo)
app.command()(synth)
app.command()(extract)
app.command()(pretrain)
app.command("add-speaker")(add_speaker)
app.command("add-speakers")(add_speakers)
app.command("export-speaker")(export_speaker)
app.command("import-speaker")(import_speaker)
app.command()(speakers)
app.command()(generate)
app.command()(render)
app.command()(evaluate)
app.command()(serve)
app.command()(benchmark)
app.command("strategies")(list_strategies)
app.command()(forget)
app.command()(history)
app.command()(rollback)
app.command()(gc)


def main() -> None:
    """Console-script entry point (``personalize``)."""
    app(prog_name="personalize")


__all__ = [
    "EXIT_ERROR",
    "EXIT_INTERRUPTED",
    "INTERRUPTED",
    "add_speaker",
    "add_speakers",
    "app",
    "benchmark",
    "demo",
    "evaluate",
    "export_speaker",
    "extract",
    "forget",
    "gc",
    "generate",
    "history",
    "import_speaker",
    "list_strategies",
    "main",
    "pretrain",
    "render",
    "rollback",
    "serve",
    "speakers",
    "synth",
]
