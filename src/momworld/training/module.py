"""The thin LightningModule around the planner: the model computes, Lightning loops.

Training step = `model(batch)` then `model.loss(batch, output)`; every loss term is logged
(`train/<term>`, `val/<term>`). Optimiser settings come from `TrainConfig` (paper Table
app_config: Adam, lr 2e-4); gradient clipping (5.0) and precision are the Trainer's.
"""

from __future__ import annotations

import math
from typing import Any

import lightning as L
import torch

from momworld.training.config import TrainConfig

__all__ = ["MomWorldModule", "lr_factor"]


class MomWorldModule(L.LightningModule):
    """Wraps any planner with `forward(batch) -> output` and `loss(batch, output) ->
    (total, terms)`, as navsim's AgentLightningModule wraps an agent."""

    def __init__(self, model: torch.nn.Module, train_config: TrainConfig) -> None:
        super().__init__()
        self.model = model
        self.train_config = train_config

    def forward(self, batch: Any) -> Any:
        return self.model(batch)

    def _step(self, batch: Any, stage: str) -> torch.Tensor:
        output = self.model(batch)
        total, terms = self.model.loss(batch, output)
        size = batch.batch_size
        on_step = stage == "train"
        # sync_dist: epoch means over all DDP replicas (a no-op on one process)
        self.log(f"{stage}/loss", total, prog_bar=True, batch_size=size, on_step=on_step,
                 on_epoch=True, sync_dist=True)
        for name, value in terms.items():
            self.log(f"{stage}/{name}", value, batch_size=size, on_step=on_step, on_epoch=True,
                     sync_dist=True)
        return total

    def training_step(self, batch: Any, batch_idx: int) -> torch.Tensor:
        return self._step(batch, "train")

    def validation_step(self, batch: Any, batch_idx: int) -> torch.Tensor:
        return self._step(batch, "val")

    def configure_optimizers(self) -> Any:
        cfg = self.train_config
        optim = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
        groups = getattr(self.model, "optimizer_groups", None)  # per-part learning rates
        params = groups(cfg.lr) if groups is not None else self.model.parameters()
        optimizer = optim(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        if cfg.lr_schedule == "constant" and cfg.warmup_steps == 0:
            return optimizer
        total = int(self.trainer.estimated_stepping_batches)
        factor = lr_factor(cfg.lr_schedule, cfg.warmup_steps, total)
        # LambdaLR scales every parameter group's own lr (the per-part multipliers stay)
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
        return {"optimizer": optimizer,
                "lr_scheduler": {"scheduler": scheduler, "interval": "step", "frequency": 1}}


def lr_factor(schedule: str, warmup_steps: int, total_steps: int):
    """The multiplier of the base lr at optimiser step s (0-based): linear warm-up to 1 over
    `warmup_steps`, then 1 ("constant") or a cosine to 0 at `total_steps` ("cosine")."""

    def factor(step: int) -> float:
        if step < warmup_steps:
            return (step + 1) / warmup_steps
        if schedule == "constant":
            return 1.0
        span = max(1, total_steps - warmup_steps)
        progress = min(1.0, (step - warmup_steps) / span)
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    return factor
