"""Trajectory vocabularies: GTRS-style float32 `.npy` arrays (N, T, 3) = (x, y, heading)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from momworld.model.validation import ModelInputError

__all__ = ["load_vocabulary", "save_vocabulary"]


def load_vocabulary(path: str | Path, num_waypoints: int | None = None) -> torch.Tensor:
    """Load (N, T, 3) float32; T must equal `num_waypoints` (the preset's data.num_waypoints)
    when given."""
    path = Path(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ModelInputError(f"{path}: cannot read a vocabulary .npy ({exc})") from exc
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ModelInputError(f"{path}: vocabulary must have shape (N, T, 3), got {arr.shape}")
    if num_waypoints is not None and arr.shape[1] != num_waypoints:
        raise ModelInputError(f"{path}: vocabulary has T={arr.shape[1]} waypoints, but "
                              f"data.num_waypoints is {num_waypoints}; build a vocabulary for "
                              "this preset")
    if not np.isfinite(arr).all():
        raise ModelInputError(f"{path}: vocabulary contains NaN or inf")
    return torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))


def save_vocabulary(vocab: torch.Tensor | np.ndarray, path: str | Path) -> None:
    """Write (N, T, 3) float32 .npy atomically."""
    import io

    from momworld.data.scene_io import atomic_write_bytes

    arr = np.asarray(vocab.detach().cpu() if isinstance(vocab, torch.Tensor) else vocab,
                     dtype=np.float32)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ModelInputError(f"vocabulary must have shape (N, T, 3), got {arr.shape}")
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())
