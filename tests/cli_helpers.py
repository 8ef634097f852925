"""Running the `momworld` CLI in-process from tests, and the refusal contract every bad input
must keep: exit 2, one line on stderr, no traceback."""

from __future__ import annotations

import sys

from momworld.cli.main import main

__all__ = ["expect_refusal", "run_cli"]


def run_cli(argv) -> int:
    """`momworld *argv` in this process; its exit code."""
    saved = sys.argv
    sys.argv = ["momworld", *map(str, argv)]
    try:
        main()
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        sys.argv = saved
    return 0


def expect_refusal(argv, capsys, *phrases: str, code: int = 2) -> str:
    """Run `momworld *argv`, expect exit `code` and exactly one stderr line holding every
    phrase (whitespace-normalised), no traceback; returns that line."""
    capsys.readouterr()
    got = run_cli(argv)
    out, err = capsys.readouterr()
    assert got == code, out + err
    line = err.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in out + err, err
    flat = " ".join(line.split())
    for phrase in phrases:
        assert phrase in flat or phrase in line, f"{phrase!r} not in {line!r}"
    return line
