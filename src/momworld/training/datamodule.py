"""Data for training: a LightningDataModule over `MomWorldDataset` (train / val splits).

The training loader is resumable: its order is a pure function of (seed, epoch, rank), and it
reports how many batches of the current epoch it has handed out, so a run resumed from a
mid-epoch checkpoint continues with exactly the batches the interrupted run had not seen yet
(Lightning saves and restores loaders that have `state_dict` / `load_state_dict`). It also
shards across DDP replicas itself, so the Trainer runs with `use_distributed_sampler=False`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

__all__ = ["AugmentedDataset", "MomWorldDataModule", "NetworkSubset", "ResumableLoader",
           "ShardedEpochSampler", "select_networks"]


class ShardedEpochSampler(Sampler[int]):
    """Indices of one replica's shard for one epoch, optionally starting part-way through.

    The dataset's indices are shuffled with a generator seeded by (seed, epoch), padded by
    wrapping to a multiple of `num_replicas` (so every replica takes the same number of steps)
    and dealt round-robin: replica r takes positions r, r + R, r + 2R, ...
    """

    def __init__(self, size: int, shuffle: bool, seed: int, num_replicas: int = 1,
                 rank: int = 0, with_epoch: bool = False) -> None:
        if size < 1:
            raise ValueError("the training split is empty")
        if not 0 <= rank < num_replicas:
            raise ValueError(f"rank {rank} outside [0, {num_replicas})")
        self.size, self.shuffle, self.seed = size, shuffle, seed
        self.num_replicas, self.rank = num_replicas, rank
        self.epoch = 0
        self.start = 0  # positions of this shard to skip (set on resume, used once)
        self.with_epoch = with_epoch  # yield (index, epoch) pairs (for `AugmentedDataset`)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return -(-self.size // self.num_replicas)

    def shard(self) -> torch.Tensor:
        """(len(self),) int64: this replica's indices for the current epoch, in order."""
        if self.shuffle:
            gen = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
            order = torch.randperm(self.size, generator=gen)
        else:
            order = torch.arange(self.size)
        total = len(self) * self.num_replicas
        order = torch.cat([order, order[: total - self.size]])  # pad by wrapping
        return order[self.rank:: self.num_replicas]

    def __iter__(self) -> Iterator[int]:
        start, self.start = self.start, 0
        if self.with_epoch:
            yield from ((i, self.epoch) for i in self.shard()[start:].tolist())
        else:
            yield from self.shard()[start:].tolist()


def select_networks(train_networks: list[str], count: int) -> list[str]:
    """`count` of the (sorted) training networks, evenly spread over the sorted list, for
    checkpoint selection (`train.select_networks`); at least one network stays in training."""
    names = sorted(set(train_networks))
    if count >= len(names):
        raise ValueError(f"train.select_networks={count}: the training split has "
                         f"{len(names)} network(s) and needs at least one left to train on")
    return [names[i] for i in sorted({int((i + 0.5) * len(names) / count)
                                      for i in range(count)})]


class NetworkSubset(Dataset):
    """The samples of `base` (a `MomWorldDataset`) whose scene is on one of `networks`, in
    `base`'s order; other attributes are `base`'s (the candidate-score cache keeps indexing
    `base`'s samples, so one cache serves the split and its subsets)."""

    def __init__(self, base: Any, networks: list[str]) -> None:
        keep = set(networks)
        self.base, self.subset_networks = base, sorted(keep)
        self.indices = [i for i in range(len(base))
                        if base.entries[base.sample_key(i)[0]].network in keep]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> Any:
        return self.base[self.indices[index]]

    def sample_key(self, index: int) -> tuple[int, int]:
        return self.base.sample_key(self.indices[index])

    def perturbed(self, index: int, *args: Any) -> Any:
        return self.base.perturbed(self.indices[index], *args)

    def recovery(self, index: int) -> Any:
        return self.base.recovery(self.indices[index])

    @property
    def networks(self) -> list[str]:
        return self.subset_networks

    def __getattr__(self, name: str) -> Any:
        if name in ("base", "indices", "subset_networks"):  # during unpickling
            raise AttributeError(name)
        return getattr(self.base, name)


class AugmentedDataset(Dataset):
    """Training samples with the ego start perturbed with probability `data.augment.perturb`
    and mirrored left-right with probability `data.augment.mirror` (in that order;
    `momworld.data.augment`). Indexed by (index, epoch) pairs (`ShardedEpochSampler(...,
    with_epoch=True)`): each draw is a pure function of (seed, epoch, index), with its own
    stream per augmentation, so a resumed run and every loader worker draw alike.
    `augment`: the `AugmentConfig` (perturbation parameters; None: no perturbation). With
    `augment.perturb_targets`, a perturbed draw takes the sample's fixed recovery start with
    its cached sub-scores (`base.recovery`) instead of a fresh offset."""

    def __init__(self, base: Any, mirror: float, seed: int, vocab: np.ndarray | None,
                 augment: Any = None) -> None:
        from momworld.data.augment import mirror_index

        self.base, self.mirror, self.seed = base, float(mirror), int(seed)
        self.augment = augment
        self.index = None if vocab is None else mirror_index(vocab)

    def __len__(self) -> int:
        return len(self.base)

    def mirrored(self, index: int, epoch: int) -> bool:
        draw = np.random.default_rng([self.seed, 1_000_003, int(epoch), int(index)]).random()
        return bool(draw < self.mirror)

    def perturbation(self, index: int, epoch: int) -> tuple[float, float, float] | None:
        """(lateral m, heading rad, longitudinal m) drawn for (index, epoch), or None: the
        draw of `momworld.data.augment.perturbation_draw`, which `momworld vocab --perturb`
        shares."""
        from momworld.data.augment import perturbation_draw

        a = self.augment
        if a is None:
            return None
        return perturbation_draw(self.seed, epoch, index, a.perturb, a.perturb_lateral,
                                 a.perturb_heading, a.perturb_longitudinal)

    def __getitem__(self, key: Any) -> Any:
        from momworld.data.augment import mirror_sample

        index, epoch = key if isinstance(key, tuple) else (key, 0)
        move, sample = self.perturbation(index, epoch), None
        if move is not None:
            a = self.augment
            if a.perturb_targets:
                sample = self.base.recovery(index)
            else:
                lateral, heading, longitudinal = move
                sample = self.base.perturbed(index, lateral, heading, a.perturb_return,
                                             a.perturb_min_speed, longitudinal)
        if sample is None:
            sample = self.base[index]
        return mirror_sample(sample, self.index) if self.mirrored(index, epoch) else sample

    def __getattr__(self, name: str) -> Any:
        if name in ("base", "mirror", "seed", "index", "augment"):  # during unpickling
            raise AttributeError(name)
        return getattr(self.base, name)


class ResumableLoader(DataLoader):
    """A DataLoader over a `ShardedEpochSampler` that can resume mid-epoch.

    `state_dict()` -> {"epoch", "batches"}: batches of that epoch already handed out.
    `load_state_dict` makes the next iteration skip them (without loading their samples).
    """

    def __init__(self, dataset: Dataset, sampler: ShardedEpochSampler, batch_size: int,
                 **kwargs: Any) -> None:
        super().__init__(dataset, batch_size=batch_size, sampler=sampler, **kwargs)
        self._batches = 0
        self._resume_batches = 0

    def __iter__(self) -> Iterator[Any]:
        skip, self._resume_batches = self._resume_batches, 0
        self.sampler.start = skip * self.batch_size
        self._batches = skip
        for batch in super().__iter__():
            self._batches += 1
            yield batch

    def state_dict(self) -> dict[str, int]:
        return {"epoch": int(self.sampler.epoch), "batches": int(self._batches)}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.sampler.set_epoch(int(state["epoch"]))
        self._resume_batches = int(state["batches"])


class MomWorldDataModule(L.LightningDataModule):
    """Train / val `MomWorldDataset`s of one data folder, batched with `collate`.

    folder: a generated data folder; config: the run's MomWorldConfig; vocab: (N, T, 3) the
    trajectory vocabulary. The training samples get their candidate sub-score targets from the
    folder's target cache for this vocabulary (`momworld targets`, built for the training
    split) when there is one; without it they train without the sub-score terms
    (`has_targets` False). Validation samples carry no sub-score targets.
    With `train.select_networks` = N, N training networks are taken out of training and the
    validation loop runs on them (so `best` and early stopping never see the val split); with
    `data.augment.mirror` / `data.augment.perturb` > 0 training samples are mirrored / get a
    perturbed ego start (`AugmentedDataset`); validation samples never are.
    """

    def __init__(self, folder: str | Path, config: Any, vocab: np.ndarray) -> None:
        super().__init__()
        self.folder, self.config, self.vocab = Path(folder), config, vocab
        self.train_set: Dataset | None = None
        self.val_set: Dataset | list | None = None
        self.has_targets = False
        self.select_networks: list[str] = []  # `train.select_networks` picks, when set

    def _dataset(self, split: str, candidate_scores: Any = None, config: Any = None,
                 recovery_scores: Any = None) -> Dataset:
        from momworld.data.dataset import MomWorldDataset

        return MomWorldDataset(self.folder, config or self.config.data, split=split,
                               vocab=self.vocab, candidate_scores=candidate_scores,
                               memoize=self.config.train.sample_cache,
                               recovery_scores=recovery_scores)

    def setup(self, stage: str | None = None) -> None:
        """Build the splits; raises ValueError (DatasetError, TargetCacheError) on bad data."""
        if self.train_set is not None:
            return
        from momworld.data.target_cache import (
            SPEC_NAME,
            TargetCache,
            TargetCacheError,
            cache_folder,
            recovery_spec,
        )

        # the split the target cache is built for (`momworld targets`): without held-out
        # kinds; held-out and selection networks are taken out of it by `NetworkSubset`
        full = replace(self.config.data, heldout_kinds=())
        train = self._dataset("train", config=full)
        augment = self.config.data.augment
        if (cache_folder(self.folder, self.vocab) / SPEC_NAME).is_file():
            cache = TargetCache(self.folder, self.vocab, dataset=train)  # checks the samples
            recovery = None
            if augment.perturb_targets and augment.perturb > 0:
                recovery = TargetCache(self.folder, self.vocab, dataset=train,
                                       recovery=recovery_spec(augment))
            train = self._dataset("train", cache, full, recovery)
            self.has_targets = True
        elif augment.perturb_targets and augment.perturb > 0:
            raise TargetCacheError(f"data.augment.perturb_targets=true needs the target cache "
                                   f"of {self.folder} and its recovery cache (`momworld "
                                   "targets DATA --vocab VOCAB.npy` and the same with "
                                   "--recovery)")
        nets = self._dataset("train").train_networks  # without the held-out kinds
        count = self.config.train.select_networks
        chosen = select_networks(nets, count) if count else []
        if chosen:  # checkpoint selection on training networks held out of training
            self.select_networks = chosen
            self.val_set = NetworkSubset(self._dataset("train", config=full), chosen)
        if chosen or len(nets) < len(train.train_networks):
            train = NetworkSubset(train, sorted(set(nets) - set(chosen)))
        if augment.mirror > 0 or augment.perturb > 0:
            train = AugmentedDataset(train, augment.mirror, self.config.train.seed,
                                     self.vocab if self.has_targets else None, augment)
        self.train_set = train
        if count:
            return
        no_val = self.config.data.val_fraction == 0  # data.val_fraction=0: no validation
        self.val_set = [] if no_val else self._dataset("val")

    def _loader_kwargs(self, dataset: Any) -> dict[str, Any]:
        from momworld.data.collate import collate

        collate_fn: Any = collate
        if self.config.model.encoder.kind.value == "camera":  # rendered surround views
            from momworld.data.cameras.views import CameraCollate

            collate_fn = CameraCollate(dataset)
        workers = self.config.train.num_workers
        return dict(collate_fn=collate_fn, num_workers=workers, persistent_workers=workers > 0)

    def _replica(self) -> tuple[int, int]:
        if self.trainer is None:
            return 1, 0
        return self.trainer.world_size, self.trainer.global_rank

    def train_dataloader(self) -> ResumableLoader:
        assert self.train_set is not None, "call setup() first"
        world, rank = self._replica()
        sampler = ShardedEpochSampler(len(self.train_set), shuffle=True,
                                      seed=self.config.train.seed, num_replicas=world, rank=rank,
                                      with_epoch=isinstance(self.train_set, AugmentedDataset))
        # the loader's own generator keeps data loading off the global RNG
        gen = torch.Generator().manual_seed(self.config.train.seed)
        return ResumableLoader(self.train_set, sampler, self.config.train.batch_size,
                               generator=gen, **self._loader_kwargs(self.train_set))

    @property
    def has_val(self) -> bool:
        self.setup()
        return len(self.val_set) > 0

    def val_dataloader(self) -> DataLoader | list:
        """In order, sharded across replicas (at most R - 1 samples repeat as padding)."""
        assert self.val_set is not None, "call setup() first"
        if len(self.val_set) == 0:
            return []
        world, rank = self._replica()
        sampler = ShardedEpochSampler(len(self.val_set), shuffle=False, seed=0,
                                      num_replicas=world, rank=rank)
        return DataLoader(self.val_set, batch_size=self.config.train.batch_size,
                          sampler=sampler, **self._loader_kwargs(self.val_set))
