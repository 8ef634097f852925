"""Trajectory vocabulary: k-means over the training split's expert futures (PROTOCOLS.md
section 4, the GTRS-Dense / Hydra-MDP layout).

The vocabulary is a plain float32 `.npy` array (N, T, 3) of ego-frame (x, y, heading) at the
preset's waypoints. Clustering uses, per waypoint, (x, y, cos heading, sin heading) (metres and
unit-circle coordinates, unweighted), so that headings are compared without a wrap; a centroid's
(x, y) is the mean of its members' and its heading the angle of their mean (cos, sin).

Recovery entries (`perturbed_futures`, `momworld vocab --perturb P`): the expert of the logs
keeps its lane centre, so a vocabulary of its futures alone has hardly an entry that returns to
the lane from beside it. With probability P a training sample adds the future of its perturbed
start (`momworld.data.augment.perturbed_scene`, the draw of `perturbation_draw` with the
preset's `data.augment` ranges), in the moved ego frame, to the clustered futures, next to its
logged one: the targets `data.augment.perturb` trains on get entries near them.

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
    "nearest_ade",
    "perturbed_futures",
    "save_vocabulary",
    "sideways_entries",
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


def perturbed_futures(dataset, probability: float, seed: int = 0, epoch: int = 0,
                      augment=None) -> tuple[np.ndarray, np.ndarray]:
    """The futures (P, T, 3) of the perturbed starts of a `MomWorldDataset`'s samples, each in
    its moved ego frame, and their sample indices (P,). Sample i is perturbed when
    `perturbation_draw(seed, epoch, i, probability, ...)` draws a move (the training loader's
    draw at the same seed and epoch); samples whose ego is too slow for the return
    (`perturbed_scene` gives None) add nothing. `augment`: the `AugmentConfig` with the
    ranges (default: the dataset config's `augment`)."""
    from momworld.data.augment import perturbation_draw, perturbed_scene

    if not 0.0 <= probability <= 1.0:
        raise VocabError(f"--perturb must be a probability in [0, 1], got {probability}")
    a = dataset.config.augment if augment is None else augment
    futures, indices = [], []
    for i in range(len(dataset)):
        move = perturbation_draw(seed, epoch, i, probability, a.perturb_lateral,
                                 a.perturb_heading, a.perturb_longitudinal)
        if move is None:
            continue
        lateral, heading, longitudinal = move
        scene_index, t = dataset.sample_key(i)
        moved = perturbed_scene(dataset.scene(scene_index), t, lateral, heading,
                                a.perturb_return, a.perturb_min_speed, longitudinal)
        if moved is None:
            continue
        futures.append(trajectory(moved, t, dataset.waypoint_steps(i)))
        indices.append(i)
    if not futures:
        return np.zeros((0, dataset.config.num_waypoints, 3)), np.zeros(0, np.int64)
    return np.stack(futures), np.asarray(indices, np.int64)


def nearest_ade(futures: np.ndarray, vocab: np.ndarray) -> np.ndarray:
    """(S,) for each future the smallest mean waypoint distance (m, x-y) to any entry: the
    oracle displacement of the vocabulary."""
    futures, vocab = np.asarray(futures, np.float64), np.asarray(vocab, np.float64)
    chunk = max(1, 4_000_000 // (vocab.shape[0] * vocab.shape[1]))  # ~64 MB per pass
    best = [np.linalg.norm(futures[s:s + chunk, None, :, :2] - vocab[None, :, :, :2],
                           axis=-1).mean(-1).min(-1) for s in range(0, len(futures), chunk)]
    return np.concatenate(best) if best else np.zeros(0)


def sideways_entries(vocab: np.ndarray, waypoint_interval: float, at: float = 3.0,
                     min_shift: float = 0.3, max_shift: float = 2.5,
                     max_heading_deg: float = 15.0) -> np.ndarray:
    """(N,) bool: entries that move sideways (a lane correction or change) rather than turn:
    lateral position at `at` s between `min_shift` and `max_shift` m either side and the final
    heading within +-`max_heading_deg` of the start."""
    vocab = np.asarray(vocab, np.float64)
    k = int(round(at / waypoint_interval)) - 1
    if not 0 <= k < vocab.shape[1]:
        raise VocabError(f"sideways_entries: {at} s is not a waypoint of a "
                         f"{vocab.shape[1]} x {waypoint_interval} s vocabulary")
    y = np.abs(vocab[:, k, 1])
    return ((y > min_shift) & (y < max_shift)
            & (np.abs(np.degrees(vocab[:, -1, 2])) < max_heading_deg))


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
