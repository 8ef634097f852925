"""Optimisation settings (paper Table app_config defaults)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TrainConfig"]


@dataclass(frozen=True)
class TrainConfig:
    optimizer: str = "adam"
    lr: float = 2e-4
    weight_decay: float = 0.0
    grad_clip: float = 5.0
    # "constant" (the paper's Adam at a fixed lr) or "cosine": linear warm-up over
    # `warmup_steps`, then cosine decay to 0 at the run's last step (max_steps, or epochs x
    # batches); for short CPU runs, where a fixed 2e-4 leaves the model undertrained
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    epochs: int = 20
    batch_size: int = 2
    precision: str = "auto"  # "auto": 16-mixed on CUDA, 32 on CPU (or "bf16-mixed")
    num_workers: int = 0
    sample_cache: int = 20000  # built samples kept in memory by each loader process
    seed: int = 0
    checkpoint_every_steps: int = 100  # the `last` checkpoint is also written at each epoch end
    # checkpoint selection without the reported validation networks: N of the training
    # networks are held out of training; the validation loop (and so `best`, and early
    # stopping) runs on them instead of the validation split (0: validate on the val split)
    select_networks: int = 0
    early_stop_patience: int = 0  # stop after N validations without a better loss (0: off)

    def __post_init__(self) -> None:
        if self.optimizer not in ("adam", "adamw"):
            raise ValueError(f"train.optimizer must be 'adam' or 'adamw', got {self.optimizer!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError("train.lr_schedule must be 'constant' or 'cosine', got "
                             f"{self.lr_schedule!r}")
        if self.warmup_steps < 0:
            raise ValueError(f"train.warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.lr <= 0:
            raise ValueError(f"train.lr must be positive, got {self.lr}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("train.epochs and train.batch_size must be >= 1")
        if self.checkpoint_every_steps < 1:
            raise ValueError("train.checkpoint_every_steps must be >= 1, "
                             f"got {self.checkpoint_every_steps}")
        if self.select_networks < 0 or self.early_stop_patience < 0:
            raise ValueError("train.select_networks and train.early_stop_patience must be "
                             ">= 0")
        if self.precision not in ("auto", "32", "32-true", "16-mixed", "bf16-mixed"):
            raise ValueError(f"train.precision: unknown value {self.precision!r}")
