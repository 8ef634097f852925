"""How much of a generated world is present: the manifest's scenes against the number its
`generate` arguments ask for, and which `--shard i/n` parts were made.

A partial world (one shard of several, or a run stopped early or with failed scenes) is
usable: vocab, targets, train and eval run on the scenes present, and say once per process, on
one warning line, how many of the scenes and shards are there and how to finish the world.
A vocabulary or target cache made from a partial world is valid for those scenes only:
`momworld targets` recomputes the shards whose samples change once the world is complete.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import re
from dataclasses import dataclass
from pathlib import Path

from momworld.data.manifest import MANIFEST_NAME, Manifest

__all__ = ["WorldCompleteness", "warn_if_partial", "world_completeness"]

log = logging.getLogger("momworld.data")
_SHARD_FOLDER = re.compile(r"shard-(\d+)-of-(\d+)")
_WARNED: set[tuple[str, int]] = set()


@dataclass(frozen=True)
class WorldCompleteness:
    """present: scenes in the manifest; expected: the `scenes` argument of `generate` (None
    when the folder was made otherwise); shards: the (i, n) of each shard manifest found."""

    present: int
    expected: int | None
    shards: tuple[tuple[int, int], ...] = ()

    @property
    def partial(self) -> bool:
        return self.expected is not None and self.present < self.expected

    @property
    def missing_shards(self) -> list[tuple[int, int]]:
        """The (i, n) not made, for each shard count n seen."""
        made = set(self.shards)
        counts = sorted({n for _, n in self.shards})
        return [(i, n) for n in counts for i in range(n) if (i, n) not in made]

    def message(self, folder: str | Path) -> str:
        text = (f"{folder} is a partial world: {self.present} of the {self.expected} scenes "
                "of its `momworld generate` arguments are present")
        missing = self.missing_shards
        if self.shards:
            made = ", ".join(f"{i}/{n}" for i, n in sorted(self.shards, key=lambda s: s[::-1]))
            text += f" (shards made: {made}"
            text += f"; missing: {', '.join(f'{i}/{n}' for i, n in missing)})" if missing \
                else ")"
        if missing:
            return (text + "; results cover only these scenes: make the missing shards with "
                    "`momworld generate --shard i/n` and the same other arguments")
        return (text + " (the run stopped early or scenes failed); results cover only these "
                "scenes: re-run `momworld generate` with the same arguments to finish it")


def world_completeness(folder: str | Path, manifest: Manifest) -> WorldCompleteness:
    expected = manifest.arguments.get("scenes")
    shards = []
    shard_root = Path(folder) / "shards"
    if shard_root.is_dir():
        for path in shard_root.glob(f"shard-*-of-*/{MANIFEST_NAME}"):
            match = _SHARD_FOLDER.fullmatch(path.parent.name)
            if match:
                shards.append((int(match[1]), int(match[2])))
    return WorldCompleteness(len(manifest.scenes), expected if isinstance(expected, int)
                             else None, tuple(sorted(shards)))


def _is_main_process() -> bool:
    """Not a worker (multiprocessing child) and not a secondary distributed rank."""
    rank = os.environ.get("RANK", os.environ.get("LOCAL_RANK", "0"))
    return multiprocessing.parent_process() is None and rank == "0"


def warn_if_partial(folder: str | Path, manifest: Manifest) -> WorldCompleteness:
    """Log one warning line (once per folder and scene count, in the main process only) when
    the world is partial; returns the completeness either way."""
    state = world_completeness(folder, manifest)
    key = (str(Path(folder).resolve()), state.present)
    if state.partial and key not in _WARNED and _is_main_process():
        _WARNED.add(key)
        log.warning("warning: %s", state.message(folder))
    return state
