"""`--executor local|ray|auto` and `--ray-address ADDR`, shared by the parallel commands."""

from __future__ import annotations

import typer

__all__ = ["executor_option", "executor_spec", "ray_address_option"]


def executor_option():
    return typer.Option("local", "--executor",
                        help="where the parallel chunks run: local (process pool), ray, or "
                             "auto (Ray when a cluster is running, else local).")


def ray_address_option():
    return typer.Option("", "--ray-address", metavar="ADDR",
                        help="Ray cluster to join (host:port or ray://host:10001); default "
                             "$RAY_ADDRESS, else a new local instance.")


def executor_spec(kind: str, address: str):
    """The `ExecutorSpec`, connected now (Ray missing or unreachable: one line, exit 2)."""
    from momworld.cli.main import UsageError
    from momworld.executor import ExecutorError, ExecutorSpec

    try:
        spec = ExecutorSpec(kind, address)
        spec.resolve()
    except ExecutorError as exc:
        raise UsageError(str(exc)) from None
    return spec
