"""`momworld` console script: one typer app, one module per sub-command group.

Each sub-command module exposes `register(app)`. A user's mistake (bad input) raises
`UsageError`; the entry point prints one line naming the problem and exits with status 2.
"""

from __future__ import annotations

import importlib
import sys

import typer
from rich.console import Console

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
    "momworld.cli.viz",
    "momworld.cli.vocab",
    "momworld.cli.targets",
    "momworld.cli.train",
    "momworld.cli.evaluate",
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


def main() -> None:
    err = Console(stderr=True, soft_wrap=True)  # one line, however long the path
    try:
        app(standalone_mode=False)
    except UsageError as exc:
        err.print(f"[bold red]error:[/] {exc}")
        sys.exit(2)
    except (typer.Exit, SystemExit) as exc:
        code = getattr(exc, "exit_code", getattr(exc, "code", 0))
        sys.exit(code or 0)
    except typer.Abort:
        err.print("aborted")
        sys.exit(130)
    except Exception as exc:  # click usage errors
        import click

        if isinstance(exc, click.ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        raise
