"""Checkpoint selection on training networks held out of training (`train.select_networks`),
a held-out network family (`data.heldout_kinds`) and mirrored training samples."""

from __future__ import annotations

import json

import numpy as np
import pytest

from momworld.config import preset_config
from momworld.data.augment import mirror_sample
from momworld.data.dataset import MomWorldDataset
from momworld.training.datamodule import AugmentedDataset, MomWorldDataModule, select_networks
from momworld.training.run import TrainRequest, train
from train_helpers import make_data_folder, write_vocab

NETS = ("grid-a", "grid-b", "grid-c", "grid-d", "random-e")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = make_data_folder(tmp_path_factory.mktemp("data"), NETS)
    write_vocab(folder / "vocab.npy")
    return folder


def _module(data, *overrides):
    cfg = preset_config("tiny", ["data.heldout_kinds=random", *overrides])
    dm = MomWorldDataModule(data, cfg, np.load(data / "vocab.npy"))
    dm.setup()
    return dm


def test_splits_keep_selection_validation_and_heldout_family_apart(data):
    dm = _module(data, "train.select_networks=1")
    val = MomWorldDataset(data, dm.config.data, "val")
    heldout = MomWorldDataset(data, dm.config.data, "heldout")
    train_nets, select_nets = set(dm.train_set.networks), set(dm.val_set.networks)
    assert heldout.networks == ["random-e"]
    assert len(val.networks) == 1 and len(select_nets) == 1 and len(train_nets) == 2
    groups = [train_nets, select_nets, set(val.networks), set(heldout.networks)]
    assert sum(len(g) for g in groups) == len(NETS) and set().union(*groups) == set(NETS)
    assert select_nets <= set(val.train_networks)  # selection networks come out of training
    assert len(dm.train_set) + len(dm.val_set) == len(MomWorldDataset(data, dm.config.data,
                                                                      "train"))
    assert all(dm.train_set.base.entries[dm.train_set.sample_key(i)[0]].network in train_nets
               for i in range(len(dm.train_set)))
    plain = _module(data)  # without the option the loop validates on the val split
    assert plain.val_set.networks == val.networks and not plain.select_networks
    with pytest.raises(ValueError, match="at least one left"):
        select_networks(["a", "b"], 2)


def test_mirror_probability_is_a_pure_function_of_seed_epoch_index(data):
    dm = _module(data, "data.augment.mirror=0.5")
    ds = dm.train_set
    assert isinstance(ds, AugmentedDataset)
    draws = [[ds.mirrored(i, epoch) for i in range(len(ds))] for epoch in range(3)]
    assert 0.2 < np.mean(draws) < 0.8 and draws[0] != draws[1]
    assert draws == [[ds.mirrored(i, e) for i in range(len(ds))] for e in range(3)]
    i = draws[0].index(True)
    np.testing.assert_array_equal(ds[(i, 0)].targets.trajectory,
                                  mirror_sample(ds.base[i]).targets.trajectory)
    j = draws[0].index(False)
    np.testing.assert_array_equal(ds[(j, 0)].targets.trajectory, ds.base[j].targets.trajectory)
    batch = next(iter(dm.train_dataloader()))  # the loader hands (index, epoch) pairs
    assert batch.targets.trajectory.shape[0] == dm.config.train.batch_size
    assert not isinstance(_module(data).train_set, AugmentedDataset)  # off by default


def test_training_selects_on_the_selection_split(data, tmp_path):
    result = train(TrainRequest(data=data, out=tmp_path / "run", preset="tiny",
                                overrides=("data.heldout_kinds=random", "train.select_networks=1",
                                           "train.early_stop_patience=1",
                                           "data.augment.mirror=0.5", "train.num_workers=0"),
                                max_steps=3, progress=False, quiet=True))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["validation"].startswith("selection split of 1 training network")
    assert result.best_val_loss is not None and np.isfinite(result.best_val_loss)


def test_a_run_recorded_before_a_field_existed_is_the_same_run():
    from momworld.training.run_folder import RunRecord, VocabRef

    new = preset_config("tiny").to_dict()
    old = json.loads(json.dumps(new))
    del old["data"]["augment"], old["train"]["select_networks"]
    vocab = VocabRef("vocab.npy", "0" * 64)
    here = RunRecord("tiny", new, vocab, "data", "f")
    assert here.differences(RunRecord("tiny", old, vocab, "data", "f")) == []
    changed = preset_config("tiny", ["data.augment.mirror=0.5"]).to_dict()
    assert here.differences(RunRecord("tiny", changed, vocab, "data", "f"))
