"""Run-level bookkeeping callbacks: replica weight digests (DDP sanity) and throughput."""

from __future__ import annotations

import hashlib
import time
from typing import Any

import lightning as L
import torch

__all__ = ["ReplicaDigest", "Throughput", "state_digest"]


def state_digest(module: torch.nn.Module) -> str:
    """sha256 over the module's state dict (names, dtypes, shapes and bytes), in name order."""
    h = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}\n".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


class ReplicaDigest(L.Callback):
    """At the end of training every replica hashes its planner's weights; the digests of all
    replicas are gathered (`digests`, one hex string a rank, rank order). DDP replicas must
    agree; a disagreement is raised as an error, since the run's weights would be ambiguous."""

    def __init__(self) -> None:
        self.digests: list[str] = []

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        full = state_digest(pl_module.model)
        # the first 7 bytes fit a non-negative int64, which every backend can gather
        local = torch.tensor(int(full[:14], 16), dtype=torch.int64, device=pl_module.device)
        gathered = trainer.strategy.all_gather(local).reshape(-1).cpu().tolist()
        self.digests = [f"{int(v):014x}" for v in gathered]
        if len(set(self.digests)) > 1:
            raise RuntimeError(f"DDP replicas ended with different weights: {self.digests}")


class Throughput(L.Callback):
    """Counts this replica's training samples and the fit loop's wall time."""

    def __init__(self) -> None:
        self.samples = 0
        self.seconds = 0.0
        self._start: float | None = None

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start = time.perf_counter()

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule,
                           outputs: Any, batch: Any, batch_idx: int) -> None:
        self.samples += int(batch.batch_size)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._start is not None:
            self.seconds = time.perf_counter() - self._start
