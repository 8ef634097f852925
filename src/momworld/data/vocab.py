"""Trajectory vocabulary: k-means over the training split's expert futures (PROTOCOLS.md
section 4, the GTRS-Dense / Hydra-MDP layout).

The vocabulary is a plain float32 `.npy` array (N, T, 3) of ego-frame (x, y, heading) at the
preset's waypoints. Clustering uses, per waypoint, (x, y, cos heading, sin heading) (metres and
unit-circle coordinates, unweighted), so that headings are compared without a wrap; a centroid's
(x, y) is the mean of its members' and its heading the angle of their mean (cos, sin).

Glossary: S training samples, N vocabulary entries, T waypoints.
"""

from __future__ import annotations

import hashlib
import io
import warnings
from pathlib import Path

import numpy as np

from momworld.data.errors import DataError
from momworld.data.scene_io import atomic_write_bytes
from momworld.data.targets import trajectory

__all__ = [
    "VocabError",
    "ego_futures",
    "fit_vocabulary",
    "load_vocabulary",
    "save_vocabulary",
    "validate_vocabulary",
    "vocabulary_digest",
]


class VocabError(DataError):
    """A vocabulary cannot be built, or a vocabulary file is unusable."""


def ego_futures(dataset) -> np.ndarray:
    """The expert future (S, T, 3) of every sample of a `MomWorldDataset`, in the ego frame at
    its planning step (the same trajectory as the sample's `targets.trajectory`)."""
    out = np.zeros((len(dataset), dataset.config.num_waypoints, 3))
    for i in range(len(dataset)):
        scene_index, t = dataset.sample_key(i)
        out[i] = trajectory(dataset.scene(scene_index), t, dataset.waypoint_steps(i))
    return out


def _features(futures: np.ndarray) -> np.ndarray:
    """(S, T, 3) -> (S, T * 4): x, y, cos, sin per waypoint."""
    h = futures[..., 2]
    feats = np.stack([futures[..., 0], futures[..., 1], np.cos(h), np.sin(h)], -1)  # (S, T, 4)
    return feats.reshape(len(futures), -1)  # (S, T * 4)


def fit_vocabulary(futures: np.ndarray, size: int, seed: int = 0, n_init: int = 3,
                   max_iter: int = 300) -> np.ndarray:
    """k-means (k-means++ initialisation, `n_init` seeded restarts) of (S, T, 3) futures into
    `size` entries. Returns float32 (N, T, 3), entries sorted by their endpoint (x, then y) so
    that the same data and seed always give the same file."""
    from sklearn.cluster import KMeans

    futures = np.asarray(futures, dtype=np.float64)
    if futures.ndim != 3 or futures.shape[-1] != 3:
        raise VocabError(f"futures: expected (S, T, 3), got {futures.shape}")
    if size < 1:
        raise VocabError(f"--size must be >= 1, got {size}")
    if len(futures) < size:
        raise VocabError(f"only {len(futures)} training samples for a vocabulary of {size} "
                         "entries; generate more scenes or choose a smaller --size")
    feats = _features(futures)
    distinct = len(np.unique(feats.round(6), axis=0))
    if distinct < size:
        raise VocabError(f"only {distinct} distinct training futures for a vocabulary of "
                         f"{size} entries; generate more varied scenes or choose --size "
                         f"<= {distinct}")
    km = KMeans(n_clusters=size, init="k-means++", n_init=n_init, max_iter=max_iter,
                random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # sklearn's own convergence chatter
        km.fit(feats)
    centres = km.cluster_centers_.reshape(size, -1, 4)  # (N, T, 4)
    vocab = np.stack([centres[..., 0], centres[..., 1],
                      np.arctan2(centres[..., 3], centres[..., 2])], -1)  # (N, T, 3)
    order = np.lexsort((vocab[:, -1, 1], vocab[:, -1, 0]))
    return vocab[order].astype(np.float32)


def validate_vocabulary(vocab: np.ndarray, num_waypoints: int | None = None,
                        name: str = "vocabulary") -> np.ndarray:
    """Check (N, T, 3), finite, and T against the preset; returns it as float32."""
    vocab = np.asarray(vocab)
    if vocab.ndim != 3 or vocab.shape[-1] != 3 or vocab.shape[0] < 1:
        raise VocabError(f"{name}: expected an (N, T, 3) array of (x, y, heading), got shape "
                         f"{vocab.shape}")
    if not np.issubdtype(vocab.dtype, np.floating) or not np.isfinite(vocab).all():
        raise VocabError(f"{name}: must hold finite floats (dtype {vocab.dtype})")
    if num_waypoints is not None and vocab.shape[1] != num_waypoints:
        raise VocabError(f"{name}: {vocab.shape[1]} waypoints per entry, the preset plans "
                         f"{num_waypoints}; build the vocabulary with the same --preset")
    return vocab.astype(np.float32, copy=False)


def save_vocabulary(path: str | Path, vocab: np.ndarray) -> None:
    """Write a plain `.npy` (N, T, 3) float32 atomically."""
    vocab = validate_vocabulary(vocab, name=str(path))
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(vocab), allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def load_vocabulary(path: str | Path, num_waypoints: int | None = None) -> np.ndarray:
    """Read and validate a vocabulary file; raises `VocabError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise VocabError(f"{path}: no such vocabulary file (make one with `momworld vocab`)")
    try:
        vocab = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise VocabError(f"{path}: not a readable .npy array ({exc})") from exc
    if not isinstance(vocab, np.ndarray):
        raise VocabError(f"{path}: expected a single .npy array, not an archive")
    return validate_vocabulary(vocab, num_waypoints, name=str(path))


def vocabulary_digest(vocab: np.ndarray) -> str:
    """sha256 of the float32 array bytes and shape; identifies a target cache's vocabulary."""
    vocab = np.ascontiguousarray(np.asarray(vocab, dtype=np.float32))
    h = hashlib.sha256(repr(vocab.shape).encode())
    h.update(vocab.tobytes())
    return h.hexdigest()
