"""Checkpoints: a Lightning `.ckpt` for exact resume, plus exported weights beside it.

Each checkpoint `NAME` (`last`, `best`) in a run's `checkpoints/` folder is four files:
- `NAME.ckpt`: Lightning's full state (weights, Adam moments, loop progress: step, epoch and
  batch within the epoch, the data loader's position) plus the RNG states (`RngState`);
  `momworld train --resume` continues from `last.ckpt`.
- `NAME.safetensors` + `NAME.json`: the planner's weights and config as `MomWorld.save` writes
  them (what `MomWorld.load` and `eval` read).
- `NAME.meta.json`: preset, full config, vocabulary reference (path and sha256), step, epoch,
  validation loss.
Every file is written to a temporary name and renamed, so a kill leaves complete files, never a
truncated one; the `.ckpt` is written first, so after a kill between the files the exports may
lag one checkpoint behind it (resume reads only the `.ckpt`).
"""

from __future__ import annotations

import io
import json
import random
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from momworld.data.scene_io import atomic_write_bytes
from momworld.model.io import CheckpointError

__all__ = ["AtomicCheckpointIO", "CheckpointError", "RngState", "RunCheckpoints",
           "read_meta"]

META_SUFFIX = ".meta.json"


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoint IO through a temporary file and a rename."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any,
                        storage_options: Any = None) -> None:
        buf = io.BytesIO()
        torch.save(checkpoint, buf)
        atomic_write_bytes(path, buf.getvalue())


class RngState(L.Callback):
    """Saves the Python, NumPy and torch (CPU and CUDA) RNG states in each checkpoint.

    On resume they are put back just before the first training batch, so what happens between
    loading and that batch (loader start, sanity checks) cannot shift the random stream.
    """

    def __init__(self) -> None:
        self._pending: dict[str, Any] | None = None

    def state_dict(self) -> dict[str, Any]:
        _, keys, pos, has_gauss, cached = np.random.get_state()
        # plain types and tensors only, so the checkpoint loads with torch.load(weights_only)
        numpy_state = {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                       "has_gauss": int(has_gauss), "cached": float(cached)}
        state = {"python": random.getstate(), "numpy": numpy_state,
                 "torch": torch.get_rng_state()}
        if torch.cuda.is_available():
            state["cuda"] = torch.cuda.get_rng_state_all()
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._pending = state_dict

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule,
                             batch: Any, batch_idx: int) -> None:
        if self._pending is None:
            return
        state, self._pending = self._pending, None
        random.setstate(state["python"])
        num = state["numpy"]
        np.random.set_state(("MT19937", num["keys"].numpy().astype(np.uint32), num["pos"],
                             num["has_gauss"], num["cached"]))
        torch.set_rng_state(state["torch"])
        if "cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda"])


class RunCheckpoints(L.Callback):
    """Writes `last` every `every_steps` optimiser steps, at each epoch end and at the last step
    (`max_steps`) or end of training, and `best` whenever the validation loss improves. `meta` (preset, config, vocab
    reference) goes into every `.meta.json`."""

    def __init__(self, folder: str | Path, every_steps: int, meta: dict[str, Any],
                 monitor: str = "val/loss") -> None:
        self.folder, self.every_steps, self.meta = Path(folder), every_steps, meta
        self.monitor = monitor
        self.best_score: float | None = None
        self.best_step: int | None = None
        self.validated_step: int | None = None  # step of the latest validation
        self._last_saved_step = -1

    @property
    def last_path(self) -> Path:
        return self.folder / "last.ckpt"

    def state_dict(self) -> dict[str, Any]:
        return {"best_score": self.best_score, "best_step": self.best_step}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.best_score = state_dict.get("best_score")
        self.best_step = state_dict.get("best_step")

    def save(self, trainer: L.Trainer, name: str) -> None:
        """Write `name`.ckpt (all ranks take part), then, on rank 0, the exported weights."""
        ckpt = self.folder / f"{name}.ckpt"
        trainer.save_checkpoint(ckpt, weights_only=False)
        if name == "last":
            self._last_saved_step = trainer.global_step
        if trainer.is_global_zero:
            self._export(trainer, name)

    def _export(self, trainer: L.Trainer, name: str) -> None:
        model = trainer.lightning_module.model
        weights = self.folder / f"{name}.safetensors"
        model.save(weights)  # weights and NAME.json (config), each written atomically
        meta = {**self.meta, "global_step": int(trainer.global_step),
                "epoch": int(trainer.current_epoch), "best_val_loss": self.best_score,
                "weights": weights.name}
        text = json.dumps(meta, indent=1, sort_keys=True) + "\n"
        atomic_write_bytes(self.folder / f"{name}{META_SUFFIX}", text.encode())

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule,
                           outputs: Any, batch: Any, batch_idx: int) -> None:
        step = trainer.global_step
        final = 0 < trainer.max_steps <= step  # a stop by --max-steps is saved here, mid-epoch
        if step > 0 and (step % self.every_steps == 0 or final):
            self.save(trainer, "last")

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or self.monitor not in trainer.callback_metrics:
            return
        score = float(trainer.callback_metrics[self.monitor])
        self.validated_step = int(trainer.global_step)
        if np.isfinite(score) and (self.best_score is None or score < self.best_score):
            self.best_score, self.best_step = score, int(trainer.global_step)
            self.save(trainer, "best")

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # Lightning also ends the epoch when --max-steps stops it part-way; a checkpoint taken
        # then would resume as if the epoch were complete, so only a full epoch is saved here
        # (even at a step already saved: the loop state now says the epoch is done).
        done = trainer.fit_loop.epoch_loop.batch_progress.current.ready
        if done >= trainer.num_training_batches:
            self.save(trainer, "last")

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._last_saved_step != trainer.global_step:
            self.save(trainer, "last")


def read_meta(weights: str | Path) -> dict[str, Any]:
    """The `.meta.json` beside an exported `NAME.safetensors` (or beside `NAME.ckpt`)."""
    path = Path(weights)
    meta_path = path.with_name(path.name.split(".")[0] + META_SUFFIX)
    if not meta_path.is_file():
        raise CheckpointError(f"{path}: no {meta_path.name} beside it (not a momworld "
                              "checkpoint; train one with `momworld train`)")
    try:
        return json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{meta_path}: unreadable checkpoint metadata ({exc})") from exc
