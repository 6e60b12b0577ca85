"""What commands print: the two consoles, strict JSON, score tables, spinners and notes.

Results go to stdout (a table, or JSON with ``--json``); progress, notes and errors go to
stderr, so that ``personalize ... --json | jq`` sees JSON alone.
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

out = Console(highlight=False)
err = Console(stderr=True, highlight=False)


def print_json(data: Any) -> None:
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
    """Arrays and paths as JSON values."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def note(message: str) -> None:
    """Print ``note: message`` on stderr (something skipped, not an error)."""
    err.print(f"note: {message}", markup=False)


@contextmanager
def warnings_as_notes() -> Iterator[None]:
    """Show the SDK's :class:`~personalize.errors.ForgettingWarning` as one ``warning: ...``
    line on stderr instead of Python's ``file:line`` form; other warnings as Python shows
    them."""
    from personalize.errors import ForgettingWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, ForgettingWarning):
            err.print(f"warning: {message}", markup=False, style="yellow")
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = shown


def fmt(value: Any, digits: int = 3) -> str:
    """A number for a table cell ('—' for missing)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if isinstance(value, float):
        return f"{value:.1f}" if abs(value) >= 100 else f"{value:.{digits}f}"
    return str(value)


def human_bytes(n: int) -> str:
    """A size in B, KB, MB or GB."""
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def progress_label(label: str, enabled: bool = True) -> str | bool:
    """A progress label for the Agent's methods (False when ``enabled`` is False, e.g. --json).

    Where stderr is a terminal the label heads a live bar; where it is a file or a CI log,
    :class:`personalize.progress.ProgressBar` writes plain lines instead (issue 17), so a
    redirected ``pretrain``, ``add-speaker`` or ``demo`` is not silent for many minutes.
    """
    return label if enabled else False


@contextmanager
def spinner(label: str, enabled: bool = True) -> Iterator[None]:
    """A transient spinner on stderr for steps of unknown length."""
    if not enabled:
        yield
        return
    with err.status(label, spinner="dots"):
        yield


TABLE_COLUMNS = (
    ("pck", "PCK ↑"), ("l1", "L1 ↓"), ("fid", "FID ↓"), ("w1_speed", "W1 ↓"), ("bc", "BC"),
    ("diversity", "div"), ("grounding_pck", "gPCK ↑"), ("grounding_bc", "gBC ↑"),
)  # fmt: skip
"""Score-table columns: the SPEC 6 scores, then the motion scores (short headers, so that the
table fits 80 columns; the caption spells them out)."""

TABLE_CAPTION = (
    "W1: speed W1 distance; BC: beat consistency (best: the truth's); div: diversity ratio "
    "(1: the truth's spread); gPCK, gBC: grounding gap, own speech minus another clip's"
)

BASELINE_ROWS = ("median", "retrieval", "source", "truth")
"""Baseline rows shown under a speaker (see personalize.baselines)."""


def scores_table(
    title: str,
    rows: dict[str, dict[str, float]],
    baselines: dict[str, dict[str, dict[str, float]]] | None = None,
) -> Table:
    """One row per speaker (or model), each followed by its baselines' rows, dimmed.

    Missing scores (older records, or a truth row's pose scores) show as '—'.
    """
    from rich import box

    table = Table(
        title=title, title_justify="left", caption=TABLE_CAPTION, caption_justify="left",
        box=box.SIMPLE_HEAD, pad_edge=False, show_edge=False,
    )  # fmt: skip
    table.add_column("speaker", no_wrap=True)
    for _, label in TABLE_COLUMNS:
        table.add_column(label, justify="right", no_wrap=True)
    for name, s in rows.items():
        table.add_row(name, *(fmt(s.get(key)) for key, _ in TABLE_COLUMNS))
        for which in BASELINE_ROWS:
            b = (baselines or {}).get(name, {}).get(which)
            if b is not None:
                cells = (fmt(b.get(key)) for key, _ in TABLE_COLUMNS)
                table.add_row(f"  {which}", *cells, style="dim")
    return table
