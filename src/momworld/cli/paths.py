"""Checks of a command's inputs and outputs made before any work starts.

An output path is checked by trying what the command will do later: the nearest folder that
exists must be a folder (not a file) and must accept a new file. Permission bits are not
enough (they do not stop root; a read-only filesystem ignores them), so a probe file is
created and removed. Nothing is left behind by a check.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from momworld.cli.main import UsageError

__all__ = ["check_finite", "check_output_dir", "check_output_file", "removed_if_refused"]


def check_finite(value: float, option: str) -> float:
    """`value` itself, or a `UsageError` when it is nan or infinite."""
    if not math.isfinite(value):
        raise UsageError(f"{option} {value}: not a finite number")
    return value


def _nearest_existing(path: Path, option: str) -> Path:
    """The deepest existing ancestor of `path` (or `path` itself), which must be a folder."""
    probe = path
    while not probe.exists():
        if probe.is_symlink():  # a dangling link: writing through it fails later
            raise UsageError(f"{option} {path}: {probe} is a broken symbolic link")
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if not probe.is_dir():
        raise UsageError(f"{option} {path}: {probe} is a file, not a folder")
    return probe


def _probe_write(folder: Path, path: Path, option: str) -> None:
    try:
        fd, name = tempfile.mkstemp(prefix=".momworld-write-check-", dir=folder)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise UsageError(f"{option} {path}: cannot write in {folder} ({reason})") from None
    os.close(fd)
    os.unlink(name)


def check_output_dir(path: Path, option: str = "--out") -> Path:
    """A folder the command will create (or add to): not a file, not under a file, writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: is a file, not a folder")
    _probe_write(_nearest_existing(path, option), path, option)
    return path


def check_output_file(path: Path, option: str = "--out") -> Path:
    """A file the command will write: not a folder, not under a file, in a writable place."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder; give a file name")
    _probe_write(_nearest_existing(path.parent, option), path, option)
    return path


def _first_missing(path: Path) -> Path | None:
    """The top-most folder on the way to `path` that does not exist yet (None if it does)."""
    missing = None
    probe = Path(path).absolute()
    while not probe.exists():
        missing, probe = probe, probe.parent
        if probe == probe.parent:
            break
    return missing


@contextmanager
def removed_if_refused(path: Path) -> Iterator[dict]:
    """Remove the folders made on the way to `path` when the block raises `UsageError` before
    it sets `state["started"] = True` (i.e. the command refused before doing any work).

    A folder that existed before is never touched: only what this command created goes."""
    created = _first_missing(path)
    state = {"started": False}
    try:
        yield state
    except UsageError:
        if created is not None and not state["started"] and created.is_dir():
            shutil.rmtree(created, ignore_errors=True)
        raise
