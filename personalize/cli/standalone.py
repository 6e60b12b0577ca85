"""Command lines outside ``personalize``: the modules ``torchrun`` launches, in the CLI's style.

``torchrun`` starts a module (``-m personalize.distributed``, ``-m personalize.parallel``), not
a subcommand of the ``personalize`` app, so each of those modules has its own one-command typer
app, made by :func:`standalone_app`, and a ``main(argv=None)`` that runs it with
:func:`run_standalone`. Their errors are the main CLI's: a
:class:`~personalize.errors.PersonalizeError` or a bad path is one ``error: ...`` line on stderr
and exit 1, a usage error exit 2, an interrupt exit 130.
"""

from __future__ import annotations

from collections.abc import Sequence

import typer

from personalize.cli.core import ErrorsAsExitCodes


def standalone_app(help: str) -> typer.Typer:
    """A typer app whose one command is its ``@app.callback(invoke_without_command=True)``.

    The command is registered as the callback of an :class:`ErrorsAsExitCodes` group, not as a
    command: typer builds a one-command app as a plain command, which would skip the group's
    error handling. The group takes no subcommands, so it parses as a command does: options may
    follow the arguments, an extra argument is an error, and the usage line names no ``COMMAND``.
    """
    return typer.Typer(
        cls=ErrorsAsExitCodes,
        help=help,
        subcommand_metavar="",
        rich_markup_mode="markdown",
        add_completion=False,
        pretty_exceptions_show_locals=False,
        context_settings={
            "help_option_names": ["-h", "--help"],
            "allow_interspersed_args": True,  # a group's default is False
            "allow_extra_args": False,  # an extra argument is an error, not a subcommand name
        },
    )


def run_standalone(app: typer.Typer, argv: Sequence[str] | None, prog_name: str) -> int:
    """Run ``app`` on ``argv`` (None: ``sys.argv[1:]``) and return its exit code.

    The app runs in click's standalone mode, so usage errors and ``--help`` print as they do in
    ``personalize``; its final ``SystemExit`` becomes the return value, for callers (tests,
    scripts) that call ``main([...])`` and for ``sys.exit(main())``.
    """
    try:
        app(args=None if argv is None else list(argv), prog_name=prog_name)
    except SystemExit as done:
        code = done.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    return 0
