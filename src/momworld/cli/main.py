"""`momworld` console script: one typer app, one module per sub-command group.

Each sub-command module exposes `register(app)`. A user's mistake (bad input) raises
`UsageError`; the entry point prints one line naming the problem and exits with status 2.
"""

from __future__ import annotations

import importlib
import sys

import typer
from rich.console import Console
from rich.markup import escape

from momworld.data.errors import DataError

__all__ = ["UsageError", "app", "main"]

app = typer.Typer(
    name="momworld",
    help="MomWorld: momentum-aware latent world model for long-horizon driving planning.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Sub-command modules, in the order they are listed by `momworld --help`.
COMMAND_MODULES = [
    "momworld.cli.demo",
    "momworld.cli.generate",
    "momworld.cli.convert",
    "momworld.cli.viz",
    "momworld.cli.vocab",
    "momworld.cli.targets",
    "momworld.cli.train",
    "momworld.cli.evaluate",
    "momworld.cli.drive",
    "momworld.cli.aggregate",
    "momworld.cli.dagger",
    "momworld.cli.bench",
]


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit status 2, no traceback."""


def _register_all() -> None:
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # that command is not part of this build
                continue
            raise
        module.register(app)


_register_all()


def _typer_error_line(exc: typer.TyperException) -> str:
    """typer's (vendored click's) usage error as one line: the message and where help is."""
    message = " ".join(exc.format_message().split())
    ctx = getattr(exc, "ctx", None)
    if ctx is not None and getattr(ctx, "command_path", None):
        message += f" (see `{ctx.command_path} --help`)"
    return message


def main() -> None:
    """Run the app; a user's mistake ends in one line and exit status 2, never a traceback.

    Errors that are not a user's mistake are not caught: their traceback is the report."""
    err = Console(stderr=True, soft_wrap=True, highlight=False)  # one line, however long
    try:
        code = app(standalone_mode=False)  # typer returns Exit's code (130 for Ctrl-C) here
    except UsageError as exc:
        err.print(f"[bold red]error:[/] {escape(str(exc))}")
        sys.exit(2)
    except DataError as exc:  # damaged data met after a command's own checks (it names the file)
        err.print(f"[bold red]error:[/] {escape(str(exc))}")
        sys.exit(2)
    except typer.Abort:
        err.print("aborted")
        sys.exit(130)
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.TyperException as exc:  # bad option value, missing argument, no such option
        if exc.format_message().strip():  # (empty when the help was shown for no arguments)
            err.print(f"[bold red]error:[/] {escape(_typer_error_line(exc))}")
        sys.exit(exc.exit_code)
    if isinstance(code, int) and code != 0:
        if code == 130:
            err.print("interrupted")
        sys.exit(code)
