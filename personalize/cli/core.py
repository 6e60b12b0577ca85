"""The typer app: the root options, and user errors turned into one line and an exit code.

Every command runs inside :class:`ErrorsAsExitCodes`: a
:class:`~personalize.errors.PersonalizeError` or a bad user path (``OSError``) prints one
``error: ...`` line on stderr and exits with :data:`EXIT_ERROR`; an interrupt prints
:data:`INTERRUPTED` and exits with :data:`EXIT_INTERRUPTED`. Commands are registered on
:data:`app` in :mod:`personalize.cli`, in the order ``personalize --help`` lists them.
"""

from __future__ import annotations

from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from personalize import __version__
from personalize.cli.options import Threads
from personalize.errors import PersonalizeError

INTERRUPTED = "interrupted; the agent is unchanged"
"""What an interrupted command prints (exit code 130)."""

EXIT_ERROR = 1
EXIT_INTERRUPTED = 130


def one_line(message: str) -> str:
    """Collapse a multi-line message into one line."""
    parts = [p.strip() for p in str(message).splitlines() if p.strip()]
    return "; ".join(parts) or "unknown error"


def fail(message: str, code: int = EXIT_ERROR) -> typer.Exit:
    """Print ``error: message`` on stderr and return the exit to raise."""
    typer.echo(f"error: {one_line(message)}", err=True)
    return typer.Exit(code)


class ErrorsAsExitCodes(TyperGroup):
    """Turns user errors into one stderr line and exit 1, interrupts into exit 130."""

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except PersonalizeError as error:
            raise fail(str(error)) from None
        except OSError as e:  # a missing or unwritable user path, a full disk
            what = f": {e.filename}" if e.filename else ""
            raise fail(f"{e.strerror or e}{what}") from None
        except KeyboardInterrupt:
            typer.echo(INTERRUPTED, err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None


app = typer.Typer(
    name="personalize",
    cls=ErrorsAsExitCodes,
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
    threads: Threads = None,
) -> None:
    """Continual personalization of co-speech gesture generation."""
    from personalize.threads import configure_threads

    configure_threads(threads)
