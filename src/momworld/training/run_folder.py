"""A training run's folder, and the rule that a run never overwrites another run's folder.

`RUN/run.json` records what defines the run: preset, full config, vocabulary (path, sha256)
and data folder (path and a fingerprint of its scene list). Reusing a folder is allowed only
to continue the same run (`--resume`) with the same definition; the training length
(`train.epochs`, `--max-steps`) and `train.num_workers` may change on resume.

Layout: run.json, checkpoints/{last,best}.{ckpt,safetensors,meta.json}, csv/, tensorboard/,
summary.json.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from momworld.data.scene_io import atomic_write_bytes

__all__ = ["RUN_RECORD", "RunFolderError", "RunRecord", "VocabRef", "file_sha256",
           "prepare_run_folder"]

RUN_RECORD = "run.json"
# config keys that may differ between a run and its resumption
RESUMABLE_KEYS = ("train.epochs", "train.num_workers")


class RunFolderError(ValueError):
    """The output folder holds something else, or `--resume` has nothing to continue."""


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class VocabRef:
    """Where the trajectory vocabulary came from: path as given and the file's sha256."""

    path: str
    sha256: str

    @classmethod
    def of(cls, path: str | Path) -> VocabRef:
        return cls(str(path), file_sha256(path))


@dataclass(frozen=True)
class RunRecord:
    preset: str
    config: dict[str, Any]
    vocab: VocabRef
    data: str
    data_fingerprint: str

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True) + "\n"

    @classmethod
    def read(cls, folder: Path) -> RunRecord:
        path = folder / RUN_RECORD
        try:
            raw = json.loads(path.read_text())
            return cls(raw["preset"], raw["config"], VocabRef(**raw["vocab"]), raw["data"],
                       raw["data_fingerprint"])
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise RunFolderError(f"{path}: unreadable run record ({exc}); choose another --out"
                                 ) from exc

    def differences(self, other: RunRecord) -> list[str]:
        """Human-readable differences that make `other` a different run."""
        out = []
        if self.preset != other.preset:
            out.append(f"preset ({other.preset!r} there, {self.preset!r} here)")
        for key in _flat_diff(_with_defaults(other.config), _with_defaults(self.config)):
            if key.split(" ")[0] not in RESUMABLE_KEYS:
                out.append(key)
        if self.vocab.sha256 != other.vocab.sha256:
            out.append(f"vocabulary ({other.vocab.path} sha256 {other.vocab.sha256[:12]} there, "
                       f"{self.vocab.path} sha256 {self.vocab.sha256[:12]} here)")
        if self.data_fingerprint != other.data_fingerprint:
            out.append(f"data ({other.data} there, {self.data} here: different scenes)")
        return out


def _with_defaults(config: dict[str, Any]) -> dict[str, Any]:
    """A recorded config with the fields added since it was written at their defaults (a
    field added to the code with its default leaves a run the same run)."""
    from momworld.config import ConfigError, MomWorldConfig

    try:
        return MomWorldConfig.from_dict(config).to_dict()
    except (ConfigError, TypeError, ValueError):
        return config


def _flat_diff(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _flat_diff(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key} ({va!r} there, {vb!r} here)")
    return out


def prepare_run_folder(out: str | Path, record: RunRecord, resume: bool) -> Path | None:
    """Make or check the run folder; returns the checkpoint to resume from (None: start anew).

    Raises RunFolderError when `out` holds another run (or anything that is not a run), when
    it holds this run with a checkpoint but `resume` is False, or when `resume` finds no run.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"--out {out}: exists and is not a folder")
    existing = out / RUN_RECORD
    if not existing.is_file():
        if resume:
            raise RunFolderError(f"--resume: {out} holds no run to continue (no {RUN_RECORD}); "
                                 "drop --resume to start one")
        if out.is_dir() and any(out.iterdir()):
            raise RunFolderError(f"--out {out}: folder is not empty and is not a momworld run; "
                                 "choose another --out")
        atomic_write_bytes(existing, record.to_json().encode())
        return None
    diffs = record.differences(RunRecord.read(out))
    if diffs:
        raise RunFolderError(f"--out {out} holds a different run, refusing to reuse it: "
                             f"{'; '.join(diffs[:4])}{' ...' if len(diffs) > 4 else ''}; "
                             "choose another --out")
    last = out / "checkpoints" / "last.ckpt"
    if not last.is_file():
        return None  # this run, stopped before its first checkpoint: start it anew
    if not resume:
        raise RunFolderError(f"--out {out} already holds this run; pass --resume to continue "
                             "it, or choose another --out")
    return last


def data_fingerprint(scene_entries: list[Any]) -> str:
    """sha256 over the sorted (scene id, file sha256) pairs of a manifest."""
    h = hashlib.sha256()
    for scene_id, sha in sorted((s.scene_id, s.sha256) for s in scene_entries):
        h.update(f"{scene_id}:{sha}\n".encode())
    return h.hexdigest()
