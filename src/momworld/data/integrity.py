"""Scene files checked against their manifest: a file is used only if its sha256 is the one the
manifest recorded when `momworld generate` wrote it.

A file is hashed once per process: the verdict is kept under the file's (path, size,
modification time in ns), so a file that changes on disk is hashed again. Worker processes can
start from the parent's verdicts (`verified_state` / `restore_verified_state`) instead of
reading every file again.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from momworld.data.errors import REPAIR_HINT
from momworld.data.scene_io import SceneFileError

__all__ = ["restore_verified_state", "verified_bytes", "verified_state", "verify_scene_file"]

# resolved path -> (size, mtime_ns, sha256) of the last time the file matched its manifest
_VERIFIED: dict[str, tuple[int, int, str]] = {}
_CHUNK = 1 << 20


def _stat(path: Path, repair: str) -> os.stat_result:
    try:
        return path.stat()
    except FileNotFoundError:
        raise SceneFileError(f"{path}: no such scene file (listed in the manifest); "
                             f"{repair}") from None
    except OSError as exc:
        raise SceneFileError(f"{path}: cannot be read ({exc})") from exc


def _stamp(path: Path, st: os.stat_result, sha256: str) -> tuple[str, tuple[int, int, str]]:
    return str(path.resolve()), (st.st_size, st.st_mtime_ns, sha256)


def _check(path: Path, size: int, digest: str, expected: str, repair: str) -> None:
    if digest != expected:
        raise SceneFileError(
            f"{path}: content differs from the manifest ({size} bytes, sha256 {digest[:12]}, "
            f"manifest {expected[:12]}): the file is truncated, damaged or was replaced; "
            f"{repair}")


def verify_scene_file(path: str | Path, sha256: str, repair: str = REPAIR_HINT) -> None:
    """Raise `SceneFileError` naming `path` (and saying `repair`, how to repair it) unless its
    content hashes to `sha256`."""
    path = Path(path)
    st = _stat(path, repair)
    key, stamp = _stamp(path, st, sha256)
    if _VERIFIED.get(key) == stamp:
        return
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            while chunk := fh.read(_CHUNK):
                h.update(chunk)
    except OSError as exc:
        raise SceneFileError(f"{path}: cannot be read ({exc})") from exc
    _check(path, st.st_size, h.hexdigest(), sha256, repair)
    _VERIFIED[key] = stamp


def verified_bytes(path: str | Path, sha256: str, repair: str = REPAIR_HINT) -> bytes:
    """The bytes of `path`, checked against `sha256` (hashed unless already verified)."""
    path = Path(path)
    st = _stat(path, repair)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SceneFileError(f"{path}: cannot be read ({exc})") from exc
    key, stamp = _stamp(path, st, sha256)
    if _VERIFIED.get(key) != stamp or len(data) != st.st_size:
        _check(path, len(data), hashlib.sha256(data).hexdigest(), sha256, repair)
        _VERIFIED[key] = stamp
    return data


def verified_state() -> dict[str, tuple[int, int, str]]:
    """This process's verdicts, to hand to worker processes."""
    return dict(_VERIFIED)


def restore_verified_state(state: dict[str, tuple[int, int, str]]) -> None:
    """Adopt a parent process's verdicts (each still tied to the file's size and mtime)."""
    _VERIFIED.update(state)
