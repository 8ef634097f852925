"""The training driver behind `momworld train`: config, run folder, Trainer, fit, summary.

Scale-out is Lightning's: `devices` processes per node over `num_nodes` nodes with DDP (gloo on
CPU, NCCL on GPU). A plain `momworld train --devices N` launches the N processes itself; under
`torchrun` or SLURM, Lightning reads the rank layout from the environment (pass the same
`--devices` / `--num-nodes` as the launcher's layout).

Precision "auto": 16-mixed on CUDA; 32-true on CPU (bf16-mixed is accepted on CPU through
`--set train.precision=bf16-mixed`, but changes the numbers, so it is not the default; on a CPU
without AMX or AVX-512-BF16, where torch emulates bf16, training says so on one warning line).
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch

from momworld.data.scene_io import atomic_write_bytes
from momworld.training.checkpoint import AtomicCheckpointIO, RngState, RunCheckpoints
from momworld.training.datamodule import MomWorldDataModule
from momworld.training.metrics_log import EpochMeans, ResumeLog, RunCSVLogger
from momworld.training.module import MomWorldModule
from momworld.training.replicas import ReplicaDigest, Throughput
from momworld.training.run_folder import RunFolderError, RunRecord, VocabRef, \
    data_fingerprint, prepare_run_folder

__all__ = ["TrainError", "TrainRequest", "TrainResult", "resolve_accelerator",
           "epoch_cap_warning", "precision_warning", "resolve_precision", "train"]

VOCAB_NAME = "vocab.npy"


class TrainError(ValueError):
    """A user's mistake in a training request (bad data folder, vocabulary, run folder...)."""


@dataclass(frozen=True)
class TrainRequest:
    data: Path
    out: Path
    preset: str = "sumo-6s"
    vocab: Path | None = None  # default: DATA/vocab.npy
    overrides: tuple[str, ...] = ()
    epochs: int | None = None
    max_steps: int | None = None
    devices: int = 1
    num_nodes: int = 1
    accelerator: str = "auto"  # "cpu" | "gpu" | "auto"
    resume: bool = False
    progress: bool = True  # Lightning's rich progress bar
    callbacks: tuple = ()  # more Lightning callbacks (e.g. a progress reporter of the caller)
    quiet: bool = False  # no Lightning banner, tips or model summary


@dataclass
class TrainResult:
    out: Path
    global_step: int
    epochs: float  # global_step / optimiser steps per epoch
    samples: int  # training samples processed by this invocation, all replicas
    seconds: float  # training time of this invocation (fit loop only)
    best_val_loss: float | None
    best_step: int | None
    resumed_from: str | None
    replica_digests: list[str] = field(default_factory=list)
    rank_zero: bool = True  # False in the other DDP processes (they print and write nothing)

    @property
    def samples_per_second(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0

    def summary_line(self) -> str:
        best = ("n/a" if self.best_val_loss is None
                else f"{self.best_val_loss:.4f} (step {self.best_step})")
        if self.samples == 0:
            return f"already at step {self.global_step}, nothing to train; run in {self.out}"
        return (f"trained to step {self.global_step} ({self.epochs:.2f} epochs): "
                f"{self.samples_per_second:.1f} samples/s, {self.seconds:.1f} s, "
                f"best val loss {best}; run in {self.out}")


def resolve_accelerator(name: str) -> str:
    if name not in ("auto", "cpu", "gpu"):
        raise TrainError(f"--accelerator {name!r}: choose cpu, gpu or auto")
    if name == "gpu" and not torch.cuda.is_available():
        raise TrainError("--accelerator gpu: no CUDA device visible; use --accelerator cpu")
    if name == "auto":
        return "gpu" if torch.cuda.is_available() else "cpu"
    return name


def resolve_precision(setting: str, accelerator: str) -> str:
    """train.precision "auto" -> "16-mixed" on GPU, "32-true" on CPU; "32" -> "32-true"."""
    if setting == "auto":
        return "16-mixed" if accelerator == "gpu" else "32-true"
    if setting == "16-mixed" and accelerator == "cpu":
        raise TrainError("train.precision=16-mixed needs a GPU; on CPU use 32 or bf16-mixed")
    return "32-true" if setting == "32" else setting


def precision_warning(setting: str, accelerator: str) -> str | None:
    """One line when train.precision asks for bf16 on a CPU that only emulates it (neither AMX
    nor AVX-512-BF16: torch's bf16 matrix products run ~90x slower than fp32 there), else None."""
    from momworld.model.precision import cpu_capability, cpu_has_fast_bf16

    if setting != "bf16-mixed" or accelerator != "cpu" or cpu_has_fast_bf16():
        return None
    isa = cpu_capability()["isa"]
    return (f"train.precision=bf16-mixed on a CPU without native bf16 (torch dispatches {isa}; "
            "no AMX or AVX-512-BF16): bf16 is emulated and far slower than fp32; use "
            "train.precision=32")


def _load_config(request: TrainRequest):
    from momworld.config import ConfigError, preset_config

    extra = [f"train.epochs={request.epochs}"] if request.epochs is not None else []
    try:
        return preset_config(request.preset, [*request.overrides, *extra])
    except ConfigError as exc:
        raise TrainError(str(exc)) from exc


def _load_vocab(request: TrainRequest, config) -> tuple[Path, np.ndarray]:
    """(path, (N, T, 3) float32) checked against the preset (T waypoints, N candidates)."""
    from momworld.model.validation import ModelInputError, check_vocabulary
    from momworld.model.vocab import load_vocabulary

    path = Path(request.vocab) if request.vocab is not None else Path(request.data) / VOCAB_NAME
    if not path.is_file():
        raise TrainError(f"vocabulary {path}: no such file; pass --vocab or build one with "
                         "`momworld vocab`")
    try:
        vocab = load_vocabulary(path, config.data.num_waypoints)  # messages name the file
    except ModelInputError as exc:
        raise TrainError(str(exc)) from exc
    try:
        check_vocabulary(vocab, config)
    except ModelInputError as exc:
        raise TrainError(f"{path}: {exc}") from exc
    return path, vocab.numpy()


def _trainer(request: TrainRequest, config, accelerator: str, callbacks: list,
             datamodule: MomWorldDataModule) -> L.Trainer:
    from lightning.pytorch.callbacks import RichProgressBar
    from lightning.pytorch.loggers import TensorBoardLogger
    from lightning.pytorch.strategies import DDPStrategy

    world = request.devices * request.num_nodes
    strategy = "auto"
    if world > 1 and accelerator == "cpu":  # share the cores between this node's processes
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // request.devices))
    if world > 1:
        strategy = DDPStrategy(process_group_backend="gloo" if accelerator == "cpu" else "nccl",
                               find_unused_parameters=True)
    callbacks = [*callbacks, *request.callbacks]
    if request.progress:
        callbacks = [*callbacks, RichProgressBar()]
    out = Path(request.out)
    steps_per_epoch = -(-len(datamodule.train_set) // (world * config.train.batch_size))
    return L.Trainer(
        accelerator=accelerator, devices=request.devices, num_nodes=request.num_nodes,
        strategy=strategy, precision=resolve_precision(config.train.precision, accelerator),
        max_epochs=config.train.epochs, max_steps=request.max_steps or -1,
        gradient_clip_val=config.train.grad_clip,
        callbacks=[EpochMeans(), ResumeLog(), *callbacks],  # EpochMeans before checkpoints
        logger=[RunCSVLogger(out), TensorBoardLogger(out, name="tensorboard", version=0)],
        plugins=[AtomicCheckpointIO()], enable_checkpointing=False,
        enable_progress_bar=request.progress, enable_model_summary=not request.quiet,
        use_distributed_sampler=False,
        limit_val_batches=None if datamodule.has_val else 0, num_sanity_val_steps=0,
        log_every_n_steps=max(1, min(50, steps_per_epoch)), deterministic=accelerator == "cpu", default_root_dir=out)


def _is_global_zero_from_env() -> bool:
    """Whether this process is global rank 0, as the launcher (Lightning's own, torchrun,
    SLURM) announces it before the Trainer exists; True for a plain single process."""
    env = os.environ
    node_zero = int(env.get("NODE_RANK", env.get("GROUP_RANK", 0))) == 0
    if "RANK" in env:
        return int(env["RANK"]) == 0
    if "LOCAL_RANK" in env:  # checked before SLURM_PROCID, as Lightning does
        return node_zero and int(env["LOCAL_RANK"]) == 0
    if "SLURM_PROCID" in env:
        return int(env["SLURM_PROCID"]) == 0
    return node_zero


@dataclass
class _Prepared:
    config: Any
    record: RunRecord
    vocab: np.ndarray
    datamodule: MomWorldDataModule
    resume_from: Path | None


def epoch_cap_warning(max_steps: int | None, epochs: int, samples: int, batch_size: int,
                      world: int = 1) -> str | None:
    """The line to print when `train.epochs` ends a run before `max_steps` (each of `world`
    processes drawing `batch_size` of `samples` a step), else None."""
    if not max_steps or max_steps <= 0 or epochs <= 0:
        return None
    per_epoch = -(-samples // (max(1, world) * batch_size))
    if epochs * per_epoch >= max_steps:
        return None
    need = -(-max_steps // max(1, per_epoch))
    return (f"train.epochs={epochs} ends this run at step {epochs * per_epoch:,} ({epochs} epochs "
            f"of {per_epoch} steps), before --max-steps {max_steps:,}; --epochs {need} reaches it")


def _prepare(request: TrainRequest) -> _Prepared:
    """Check every input and the run folder before anything is trained or written."""
    from momworld.data.manifest import ManifestError, read_manifest

    config = _load_config(request)
    data, out = Path(request.data), Path(request.out)
    try:
        manifest = read_manifest(data)
    except ManifestError as exc:
        raise TrainError(str(exc)) from exc
    vocab_path, vocab = _load_vocab(request, config)
    record = RunRecord(request.preset, config.to_dict(), VocabRef.of(vocab_path), str(data),
                       data_fingerprint(manifest.scenes))
    datamodule = MomWorldDataModule(data, config, vocab)
    try:
        datamodule.setup()
        if _is_global_zero_from_env():
            resume_from = prepare_run_folder(out, record, request.resume)
        else:  # rank 0 has checked (and made) the folder; the others only follow it
            last = out / "checkpoints" / "last.ckpt"
            resume_from = last if request.resume and last.is_file() else None
    except (RunFolderError, ValueError) as exc:
        raise TrainError(str(exc)) from exc
    if not datamodule.has_targets and _is_global_zero_from_env():
        from rich.console import Console

        Console(stderr=True, soft_wrap=True).print(  # one line in a log file
            f"[yellow]warning:[/] {data} has no target cache for vocabulary {vocab_path}: "
            "training without the sub-score terms; build it with `momworld targets`")
    cap = epoch_cap_warning(request.max_steps, config.train.epochs, len(datamodule.train_set),
                            config.train.batch_size, request.devices * request.num_nodes)
    if cap and _is_global_zero_from_env():
        from rich.console import Console

        Console(stderr=True, soft_wrap=True).print(f"[yellow]warning:[/] {cap}")
    return _Prepared(config, record, vocab, datamodule, resume_from)


@contextmanager
def _lightning_info(shown: bool):
    """Lightning's info lines (accelerator banner, tips, stop reason) and its deprecation
    notices about torch's pytree on or off."""
    logger = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    level = logger.level
    with warnings.catch_warnings():
        if not shown:
            logger.setLevel(logging.WARNING)
            warnings.filterwarnings("ignore", message=".*LeafSpec.*is deprecated")
        try:
            yield
        finally:
            logger.setLevel(level)


@contextmanager
def _no_uninitialized_fill():
    """The CPU Trainer runs with torch's deterministic algorithms, and with them torch fills
    every uninitialised allocation with NaN by default (to expose reads of memory no kernel
    wrote). No kernel here reads such memory (with the fill on, the loss and gradients are finite
    and bitwise those without it, tests/training/test_step_cost.py), so the fill only costs: a
    sumo-6s step 1.02-1.04x CPU time (`benchmarks/bench_training.py --trainer`). Restored after."""
    import torch.utils.deterministic as det

    before = det.fill_uninitialized_memory
    det.fill_uninitialized_memory = False
    try:
        yield
    finally:
        det.fill_uninitialized_memory = before


def train(request: TrainRequest) -> TrainResult:
    """Train (or continue, with `resume`) one run; raises TrainError for a user's mistake."""
    from momworld.model.planner import MomWorld

    accelerator = resolve_accelerator(request.accelerator)  # before the run folder is made
    prep = _prepare(request)
    slow = precision_warning(prep.config.train.precision, accelerator)
    if slow and _is_global_zero_from_env():
        from rich.console import Console

        Console(stderr=True, soft_wrap=True).print(f"[yellow]warning:[/] {slow}")
    config, out = prep.config, Path(request.out)
    L.seed_everything(config.train.seed, workers=True, verbose=False)
    model = MomWorld(config, torch.from_numpy(prep.vocab))
    meta = {"preset": prep.record.preset, "config": prep.record.config,
            "vocab": asdict(prep.record.vocab)}
    checkpoints = RunCheckpoints(out / "checkpoints", config.train.checkpoint_every_steps, meta)
    digest, throughput = ReplicaDigest(), Throughput()
    module = MomWorldModule(model, config.train)
    callbacks = [checkpoints, RngState(), digest, throughput]
    if config.train.early_stop_patience and prep.datamodule.has_val:
        from lightning.pytorch.callbacks import EarlyStopping

        callbacks.append(EarlyStopping(monitor="val/loss", mode="min",
                                       patience=config.train.early_stop_patience,
                                       check_on_train_epoch_end=False))
    with _lightning_info(not request.quiet), _no_uninitialized_fill():
        trainer = _trainer(request, config, accelerator, callbacks, prep.datamodule)
        trainer.fit(module, datamodule=prep.datamodule, ckpt_path=prep.resume_from,
                    weights_only=True)
        if prep.datamodule.has_val and checkpoints.validated_step != trainer.global_step \
                and throughput.samples > 0:  # stopped between validations: score the final
            trainer.validate(module, datamodule=prep.datamodule, verbose=False)  # weights
    per_epoch = max(1, int(trainer.num_training_batches))
    result = TrainResult(out, int(trainer.global_step), trainer.global_step / per_epoch,
                         throughput.samples * trainer.world_size, throughput.seconds,
                         checkpoints.best_score, checkpoints.best_step,
                         None if prep.resume_from is None else str(prep.resume_from),
                         digest.digests, trainer.is_global_zero)
    if trainer.is_global_zero:
        summary = {**asdict(result), "out": str(out), "has_subscore_targets":
                   prep.datamodule.has_targets, "samples_per_second": result.samples_per_second,
                   "world_size": trainer.world_size, "precision": str(trainer.precision),
                   "validation": (f"selection split of {len(prep.datamodule.select_networks)} "
                                  "training network(s): " + ", ".join(
                                      prep.datamodule.select_networks))
                   if prep.datamodule.select_networks else "val split",
                   "accelerator": accelerator}
        text = json.dumps(summary, indent=1, sort_keys=True) + "\n"
        atomic_write_bytes(out / "summary.json", text.encode())
    return result
