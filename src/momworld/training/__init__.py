"""Training: a thin Lightning module around the planner, resumable data loading, checkpoints
and the `momworld train` driver (the model package itself holds no training loop).

`TrainConfig` is imported eagerly (every config needs it); the rest loads on first use, so
importing a config does not import Lightning.
"""

from importlib import import_module

from momworld.training.config import TrainConfig

_LAZY = {
    "AtomicCheckpointIO": "checkpoint", "RngState": "checkpoint", "RunCheckpoints": "checkpoint",
    "read_meta": "checkpoint",
    "MomWorldDataModule": "datamodule", "ResumableLoader": "datamodule",
    "ShardedEpochSampler": "datamodule",
    "MomWorldModule": "module",
    "ReplicaDigest": "replicas", "Throughput": "replicas", "state_digest": "replicas",
    "TrainError": "run", "TrainRequest": "run", "TrainResult": "run",
    "resolve_accelerator": "run", "resolve_precision": "run", "train": "run",
    "RunFolderError": "run_folder", "RunRecord": "run_folder", "VocabRef": "run_folder",
    "file_sha256": "run_folder", "prepare_run_folder": "run_folder",
}

__all__ = ["TrainConfig", *sorted(_LAZY)]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f"momworld.training.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'momworld.training' has no attribute {name!r}")
