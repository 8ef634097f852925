"""The training step's avoidable work removed without changing its numbers: the one-pass
collate, and no NaN fill of uninitialised memory under the CPU Trainer's deterministic mode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.utils.deterministic as det
from train_helpers import make_data_folder, write_vocab

from momworld.config import preset_config
from momworld.data.collate import _tensor, collate
from momworld.data.dataset import MomWorldDataset
from momworld.model.example_inputs import arc_vocabulary, example_batch
from momworld.model.planner import MomWorld


def _two_pass(arrays):
    """The stacking before: a batch in the samples' dtype, then a cast."""
    stacked = np.stack(arrays)
    if stacked.dtype == bool:
        return stacked
    return stacked.astype(np.int64 if np.issubdtype(stacked.dtype, np.integer) else np.float32)


def _leaves(obj, prefix=""):
    """(name, tensor) of every tensor in a nested dataclass batch."""
    for name, value in vars(obj).items():
        if isinstance(value, torch.Tensor):
            yield prefix + name, value
        elif hasattr(value, "__dataclass_fields__"):
            yield from _leaves(value, f"{prefix}{name}.")


def test_collate_is_bitwise_the_two_pass_stacking(tmp_path):
    from dataclasses import fields

    folder = make_data_folder(tmp_path / "data", networks=("net-a", "net-b"), steps=60)
    samples = [MomWorldDataset(folder, preset_config("tiny").data)[i] for i in (0, 3, 7)]
    batch = collate(samples)
    got = dict(_leaves(batch.targets, "targets."))
    for f in fields(samples[0].targets.future_observations):
        want = _two_pass([getattr(s.targets.future_observations, f.name) for s in samples])
        t = got[f"targets.future_observations.{f.name}"]
        assert t.dtype == torch.from_numpy(want).dtype and np.array_equal(t.numpy(), want)
    for name in ("trajectory", "future_ego", "future_agents", "future_presence",
                 "eval_boxes", "eval_boxes_mask"):
        want = _two_pass([getattr(s.targets, name) for s in samples])
        t = got[f"targets.{name}"]
        assert t.dtype == torch.from_numpy(want).dtype and np.array_equal(t.numpy(), want)
    assert batch.inputs.current.agents.dtype == torch.float32
    ints = _tensor([np.arange(3, dtype=np.int32)] * 2)
    assert ints.dtype == torch.int64 and ints.tolist() == [[0, 1, 2]] * 2


def _loss_and_grads(model, batch):
    torch.manual_seed(7)  # the same vocabulary dropout and flow noise
    model.zero_grad(set_to_none=True)
    out = model(batch)
    total, _ = model.loss(batch, out)
    total.backward()
    return total.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]


def test_no_uninitialised_fill_keeps_the_loss_and_gradients_bitwise():
    cfg = preset_config("tiny")
    d = cfg.data
    torch.manual_seed(0)
    model = MomWorld(cfg, arc_vocabulary(cfg.model.scorer.num_candidates, d.num_waypoints,
                                         d.waypoint_interval)).train()
    state = {k: v.clone() for k, v in model.state_dict().items()}
    batch = example_batch(d, 4, num_candidates=cfg.model.scorer.num_candidates, seed=3)
    before = det.fill_uninitialized_memory
    results = []
    torch.use_deterministic_algorithms(True)
    try:
        for fill in (True, False):
            det.fill_uninitialized_memory = fill
            model.load_state_dict(state)  # the loss moves the imitation prior's buffers
            results.append(_loss_and_grads(model, batch))
    finally:
        torch.use_deterministic_algorithms(False)
        det.fill_uninitialized_memory = before
    (la, ga), (lb, gb) = results
    assert torch.isfinite(la) and torch.equal(la, lb)  # a NaN read would show with the fill
    assert len(ga) == len(gb) > 10 and all(torch.equal(x, y) for x, y in zip(ga, gb))


def test_train_runs_without_the_fill_and_restores_it(tmp_path):
    import lightning as L

    from momworld.training.run import TrainRequest, train

    seen = []

    class Probe(L.Callback):
        def on_train_batch_start(self, *args):
            seen.append((det.fill_uninitialized_memory,
                         torch.are_deterministic_algorithms_enabled()))

    folder = make_data_folder(tmp_path / "data")
    write_vocab(folder / "vocab.npy")
    before = det.fill_uninitialized_memory
    torch.set_num_threads(1)
    try:
        train(TrainRequest(data=folder, out=tmp_path / "run", preset="tiny", accelerator="cpu",
                           progress=False, quiet=True, max_steps=1, callbacks=(Probe(),)))
    finally:
        torch.use_deterministic_algorithms(False)
    assert seen == [(False, True)]
    assert det.fill_uninitialized_memory is before


@pytest.fixture(autouse=True)
def _threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)
