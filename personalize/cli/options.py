"""Options and arguments that several commands share, defined once, and their value parsers.

Typer reads a parameter's CLI shape from its ``Annotated`` metadata. An option whose every use
is the same is one alias here (``agent_dir: AgentDir``, ``wait: Wait``); one whose help text
names what the command does is a small factory used as that metadata::

    as_json: Annotated[bool, json_flag("the scores")] = False
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.models import OptionInfo

from personalize.errors import ConfigError

# rich_help_panel names: how `--help` groups a command's options
DATA = "Data"
TRAINING = "Training"
OUTPUT = "Output"
STORAGE = "Agent storage"
SIZE = "Size"

AgentDir = Annotated[Path, typer.Argument(metavar="AGENT_DIR", help="The agent directory.")]
"""The AGENT_DIR argument every agent command takes."""

Wait = Annotated[
    float,
    typer.Option(
        help="Seconds to wait for another process holding the agent.", rich_help_panel=STORAGE
    ),
]
"""``--wait SECONDS`` of the commands that change an agent (default 600 where used)."""

Threads = Annotated[
    int | None,
    typer.Option(
        help="CPU threads for torch (default: the cores not busy with other work).",
        envvar="PERSONALIZE_THREADS",
        min=1,
    ),
]
"""The root ``--threads N`` option (also ``$PERSONALIZE_THREADS``)."""


def json_flag(what: str, panel: str | None = OUTPUT) -> OptionInfo:
    """``--json``: "Print WHAT as JSON." (a bool flag, default False where used)."""
    return typer.Option("--json", help=f"Print {what} as JSON.", rich_help_panel=panel)


def iterations_option(help: str) -> OptionInfo:
    """``--iterations N`` (N >= 1; None keeps the default the help names)."""
    return typer.Option(help=help, min=1, rich_help_panel=TRAINING)


def seed_option(help: str, panel: str | None = TRAINING) -> OptionInfo:
    """``--seed N``."""
    return typer.Option(help=help, rich_help_panel=panel)


def license_option(help: str) -> OptionInfo:
    """``--license TEXT``: the license or consent note recorded with a speaker's data."""
    return typer.Option(help=help, rich_help_panel=DATA)


def match_audio_option(panel: str | None = DATA) -> OptionInfo:
    """``--match-audio WEIGHT``: the speech term of motion matching (None: the library's)."""
    return typer.Option(
        "--match-audio",
        metavar="WEIGHT",
        min=0.0,
        help="With --match-motion: weight of the speech term of the matching cost (0: match "
        "on poses only; default: personalize.matching.DEFAULT_AUDIO_WEIGHT).",
        rich_help_panel=panel,
    )


# ------------------------------------------------------------------------------ value parsers


def check_minutes(minutes: float) -> None:
    """Refuse a ``--minutes`` that is neither 0 (all data) nor a positive number."""
    if minutes < 0 or not math.isfinite(minutes):
        raise ConfigError(f"--minutes must be 0 (all data) or positive, got {minutes}")


def split_names(value: str | None, what: str) -> list[str] | None:
    """A comma-separated list option → names (None when not given)."""
    if value is None:
        return None
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise ConfigError(f"{what} is empty; give comma-separated names")
    return names


def parse_settings(items: list[str] | None) -> dict[str, Any]:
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


def match_audio_weight(weight: float | None, matching: bool) -> float:
    """The speech weight of motion matching that ``--match-audio`` asks for.

    Raises:
        ConfigError: ``--match-audio`` without ``--match-motion``.
    """
    from personalize.matching import DEFAULT_AUDIO_WEIGHT

    if weight is not None and not matching:
        raise ConfigError("--match-audio weighs speech in motion matching: add --match-motion")
    return DEFAULT_AUDIO_WEIGHT if weight is None else weight
