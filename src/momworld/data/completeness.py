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

from momworld.data.errors import REPAIR_HINT
from momworld.data.manifest import MANIFEST_NAME, Manifest

__all__ = ["WorldCompleteness", "generate_command", "repair_hint", "warn_if_partial",
           "world_completeness"]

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

    def message(self, folder: str | Path, arguments: dict | None = None) -> str:
        """The warning line; with the manifest's `arguments`, the command that finishes it."""
        text = (f"{folder} is a partial world: {self.present} of the {self.expected} scenes "
                "of its `momworld generate` arguments are present")
        missing = self.missing_shards
        if self.shards:
            made = ", ".join(f"{i}/{n}" for i, n in sorted(self.shards, key=lambda s: s[::-1]))
            text += f" (shards made: {made}"
            text += f"; missing: {', '.join(f'{i}/{n}' for i, n in missing)})" if missing \
                else ")"
        if missing:
            command = generate_command(folder, arguments or {}, missing[0])
            more = f" (likewise --shard {', '.join(f'{i}/{n}' for i, n in missing[1:])})" \
                if len(missing) > 1 else ""
            return (text + "; results cover only these scenes: make the missing shards with "
                    + (f"`{command}`{more}" if command else
                       "`momworld generate --shard i/n` and the same other arguments"))
        command = generate_command(folder, arguments or {})
        return (text + " (the run stopped early or scenes failed); results cover only these "
                "scenes: re-run " + (f"`{command}`" if command else
                                     "`momworld generate` with the same arguments")
                + " to finish it")


def generate_command(folder: str | Path, arguments: dict,
                     shard: tuple[int, int] | None = None) -> str | None:
    """The `momworld generate` command line with a manifest's arguments (None when the folder
    was not made by `generate`). A user's network appears as `--net NAME` (its path is not
    recorded: give the same file)."""
    try:
        parts = [f"momworld generate --out {folder} --scenes {int(arguments['scenes'])}",
                 f"--seconds {float(arguments['seconds']):g} --seed {int(arguments['seed'])}"]
        nets = [str(n).rsplit(":", 1)[0] for n in arguments.get("nets", [])]
        parts += [f"--net {name}" for name in nets]
        networks = int(arguments["networks"])
        if networks != (0 if nets else 4):
            parts.append(f"--networks {networks}")
        parts.append(f"--kinds {','.join(arguments['kinds'])} --density "
                     f"{float(arguments['density']):g} --warmup {float(arguments['warmup']):g}")
        if arguments.get("pedestrians"):
            parts.append("--pedestrians")
        parts += [f"--sumo-arg={a}" for a in arguments.get("sumo_args", [])]
    except (KeyError, TypeError, ValueError):
        return None
    if shard is not None:
        parts.append(f"--shard {shard[0]}/{shard[1]}")
    return " ".join(parts)


def repair_hint(folder: str | Path, manifest: Manifest) -> str:
    """How a damaged scene of this folder is repaired: the generate command that made it."""
    command = generate_command(folder, manifest.arguments)
    if command is None:
        return REPAIR_HINT
    return f"re-run `{command}` (the arguments in its manifest) to repair it"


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
        log.warning("warning: %s", state.message(folder, manifest.arguments))
    return state
