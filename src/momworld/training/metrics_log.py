"""A run's metric log survives a kill and continues across `--resume`.

- `RunCSVLogger`: one log per run, `RUN/csv/version_0/metrics.csv` (Lightning's `CSVLogger`
  layout and columns). Rows are appended and flushed to disk at every log step (Lightning keeps
  100 steps in memory), a header change rewrites the file through a temporary file and a
  rename, and an existing log is continued instead of deleted. `keep_before(step)` drops the
  rows of steps a resumed run will do again (those after its checkpoint), so the log holds each
  step once.
- `EpochMeans`: Lightning accumulates the epoch means of the training metrics in memory, so a
  run resumed mid-epoch would average only the steps after the resume. The running sums
  (value x batch size and the batch count of every epoch-mean metric) go into each checkpoint
  and are added back on the first resumed step: the epoch rows then equal an uninterrupted
  run's. This reads Lightning's result collection (`training_epoch_loop._results`), which is
  internal API (checked against lightning 2.6).

`ResumeLog` is the callback that calls `keep_before(global step)` when training starts.
"""

from __future__ import annotations

import csv
import os
import tempfile
from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.loggers.logger import rank_zero_experiment
from lightning.pytorch.utilities import rank_zero_only

__all__ = ["EpochMeans", "ResumeLog", "RunCSVLogger"]


def _write_rows(path: Path, fieldnames: list[str], rows: list[dict]) -> None:
    """Write a whole CSV file atomically (temporary file, fsync, rename)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=fieldnames)
            writer.writeheader()
            writer.writerows(rows)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


class _AppendingWriter(ExperimentWriter):
    """Lightning's CSV writer that continues an existing file and syncs every append."""

    def _check_log_dir_exists(self) -> None:  # Lightning deletes an existing metrics.csv here
        path = Path(self.metrics_file_path)
        if path.is_file():
            with path.open(newline="") as fh:
                self.metrics_keys = list(csv.DictReader(fh).fieldnames or [])

    def save(self) -> None:
        super().save()
        if os.path.isfile(self.metrics_file_path):
            with open(self.metrics_file_path, "rb+") as fh:
                os.fsync(fh.fileno())

    def _rewrite_with_new_header(self, fieldnames: list[str]) -> None:
        path = Path(self.metrics_file_path)
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        _write_rows(path, fieldnames, rows)

    def keep_before(self, step: int) -> int:
        """Drop the rows logged at `step` or later; returns how many were dropped."""
        self.metrics = []
        path = Path(self.metrics_file_path)
        if not path.is_file():
            return 0
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            fieldnames, rows = list(reader.fieldnames or []), list(reader)
        kept = [r for r in rows if r.get("step") not in (None, "") and float(r["step"]) < step]
        if len(kept) < len(rows):
            _write_rows(path, fieldnames, kept)
        self.metrics_keys = fieldnames
        return len(rows) - len(kept)


class RunCSVLogger(CSVLogger):
    """`RUN/csv/version_0/metrics.csv`, flushed at every log step and continued on resume."""

    def __init__(self, run_folder: str | Path) -> None:
        super().__init__(run_folder, name="csv", version=0, flush_logs_every_n_steps=1)

    @property
    @rank_zero_experiment
    def experiment(self) -> _AppendingWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _AppendingWriter(log_dir=self.log_dir)
        return self._experiment

    @rank_zero_only
    def keep_before(self, step: int) -> None:
        self.experiment.keep_before(step)


class ResumeLog(L.Callback):
    """When training starts (after a checkpoint is restored), drop the log rows of the steps
    that will be run again (the logged step of a training row is global step - 1)."""

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        for logger in trainer.loggers:
            if isinstance(logger, RunCSVLogger):
                logger.keep_before(trainer.global_step)


def _epoch_sums(trainer: L.Trainer) -> dict[str, Any]:
    """Running (value x batch size, batch count) of every epoch-mean training metric."""
    from lightning.pytorch.trainer.connectors.logger_connector.result import _ResultMetric

    out = {}
    for key, metric in trainer.fit_loop.epoch_loop._results.items():
        if (isinstance(metric, _ResultMetric) and metric.is_tensor and metric.meta.on_epoch
                and metric.meta.is_mean_reduction):
            out[key] = {"value": metric.value.detach().clone(),
                        "count": metric.cumulated_batch_size.detach().clone()}
    return out


class EpochMeans(L.Callback):
    """Carries the training epoch means' running sums through a checkpoint (see the module's
    docstring). Put it before the checkpoint callback, so that the first resumed step has its
    sums back before anything saves them again."""

    def __init__(self) -> None:
        self._trainer: L.Trainer | None = None
        self._pending: dict[str, Any] | None = None

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        self._trainer = trainer

    def state_dict(self) -> dict[str, Any]:
        trainer = self._trainer
        if trainer is None:
            return {}
        loop = trainer.fit_loop.epoch_loop
        sums = _epoch_sums(trainer)
        world = trainer.world_size
        for entry in sums.values():  # every replica takes an equal share of the global sums
            for name in ("value", "count"):
                total = trainer.strategy.reduce(entry[name].double(), reduce_op="sum")
                entry[name] = (total / world).cpu() if world > 1 else entry[name].cpu()
        return {"epoch": int(trainer.current_epoch),
                "batches": int(loop.batch_progress.current.completed), "sums": sums}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._pending = state_dict or None

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule,
                           outputs: Any, batch: Any, batch_idx: int) -> None:
        if self._pending is None:
            return
        state, self._pending = self._pending, None
        if state["epoch"] != trainer.current_epoch or \
                state["batches"] >= trainer.num_training_batches:
            return  # the checkpoint closed its epoch: this one starts from nothing
        results = trainer.fit_loop.epoch_loop._results
        for key, saved in state["sums"].items():
            metric = results.get(key)
            if metric is None:
                continue
            metric.value = metric.value + saved["value"].to(metric.value)
            metric.cumulated_batch_size = (metric.cumulated_batch_size
                                           + saved["count"].to(metric.cumulated_batch_size))
