"""The shards of a target cache on disk: their files, their keys, and whether each is usable.

A shard is usable only when its done marker holds the key that the cache description expects
for it (a sha256 over the vocabulary, the data config and its samples' scene-file sha256 and
log step: a scene whose content changed changes the key of every shard holding its samples)
and both arrays have the expected dtype, shape and file size (a truncated `.npy` is caught
here, not by a memory map in the middle of training).

Glossary: S_k samples of shard k, N vocabulary entries.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["array_problem", "shard_paths", "shard_problem", "stale_shard_files"]

# shard part -> (dtype, trailing shape after (S_k, N))
SHARD_ARRAYS = {"scores": (np.dtype(np.uint8), (7,)), "imitation": (np.dtype(np.float16), ())}


def shard_paths(folder: Path, shard: int) -> dict[str, Path]:
    stem = f"shard-{shard:05d}"
    return {part: folder / f"{stem}.{part}.{ext}"
            for part, ext in (("scores", "npy"), ("imitation", "npy"), ("done", "json"))}


def array_problem(path: Path, shape: tuple[int, ...], dtype: np.dtype) -> str | None:
    """Why the `.npy` at `path` is not a complete `dtype` array of `shape` (None: it is)."""
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                    else np.lib.format.read_array_header_2_0)
            got_shape, fortran, got_dtype = read(fh)
            offset, size = fh.tell(), os.fstat(fh.fileno()).st_size
    except FileNotFoundError:
        return f"{path}: missing"
    except (OSError, ValueError) as exc:
        return f"{path}: not a readable .npy array ({exc})"
    if tuple(got_shape) != tuple(shape) or got_dtype != dtype or fortran:
        return f"{path}: holds {got_dtype} {tuple(got_shape)}, expected {dtype} {tuple(shape)}"
    expected = offset + int(np.prod(shape)) * dtype.itemsize
    if size != expected:
        return f"{path}: {'truncated' if size < expected else 'too long'} ({size} bytes of " \
               f"{expected})"
    return None


def shard_problem(folder: Path, spec, shard: int) -> str | None:
    """Why shard `shard` of the cache in `folder` (description `spec`, a `CacheSpec`) cannot be
    used: "unfinished", a changed key, or a damaged array; None when it is finished and intact."""
    paths = shard_paths(folder, shard)
    if not paths["done"].is_file():
        return "unfinished"
    try:
        done = json.loads(paths["done"].read_text())
    except (OSError, ValueError) as exc:
        return f"{paths['done']}: unreadable ({exc})"
    if not isinstance(done, dict) or done.get("samples_sha256") != spec.shard_keys[shard]:
        return (f"shard {shard} was computed from other samples or scene files (a scene was "
                "changed or regenerated since)")
    start, stop = spec.shard_range(shard)
    for part, (dtype, tail) in SHARD_ARRAYS.items():
        problem = array_problem(paths[part], (stop - start, spec.vocab_shape[0], *tail), dtype)
        if problem is not None:
            return problem
    return None


def stale_shard_files(folder: Path, num_shards: int) -> list[Path]:
    """Files of shards k >= num_shards (left by a longer sample list)."""
    stale = []
    for path in folder.glob("shard-*.*"):
        index = path.name.split(".")[0].removeprefix("shard-")
        if index.isdigit() and int(index) >= num_shards:
            stale.append(path)
    return sorted(stale)
