"""Samples whose trajectory is no example (unlabelled closed-loop samples): the imitation and
MoFlow losses leave them out, the sub-score and world losses keep them."""

from __future__ import annotations

import dataclasses

import torch

from momworld.model.scorer import plan_loss


def _out(b: int, n: int):
    torch.manual_seed(0)
    out = type("Out", (), {})()
    out.imitation_logits = torch.randn(b, n, requires_grad=True)
    out.subscore_logits = torch.randn(b, n, 7, requires_grad=True)
    out.candidate_index = torch.arange(n)
    return out


def test_plan_loss_imitation_averages_over_valid_rows_only():
    out = _out(3, 4)
    vocab, expert, scores = torch.randn(4, 12, 3), torch.randn(3, 12, 3), torch.rand(3, 4, 7)
    args = ((1.0,) * 7, 1.0, 1)
    full = plan_loss(out, vocab, expert, scores, *args)
    same = plan_loss(out, vocab, expert, scores, *args, None, torch.tensor([True] * 3))
    assert all(torch.equal(full[k], same[k]) for k in full)
    masked = plan_loss(out, vocab, expert, scores, *args, None,
                       torch.tensor([True, False, True]))
    keep = type("Out", (), {})()
    keep.imitation_logits = out.imitation_logits[[0, 2]]
    keep.subscore_logits, keep.candidate_index = out.subscore_logits[[0, 2]], out.candidate_index
    alone = plan_loss(keep, vocab, expert[[0, 2]], scores[[0, 2]], *args)
    torch.testing.assert_close(masked["imitation"], alone["imitation"])
    for k in full:  # the sub-score terms keep every sample
        if k.startswith("bce"):
            assert torch.equal(masked[k], full[k])
    none = plan_loss(out, vocab, expert, scores, *args, None, torch.tensor([False] * 3))
    assert float(none["imitation"].detach()) == 0.0
    none["imitation"].backward()  # still in the graph, no gradient
    assert not out.imitation_logits.grad.any()


def test_model_loss_skips_invalid_trajectories(model, batch):
    assert model.config.model.flow.enabled  # the tiny preset trains MoFlow too
    model.train()
    mask = torch.tensor([True, False, True])
    targets = dataclasses.replace(batch.targets, trajectory_valid=mask)
    moved = dataclasses.replace(batch, targets=targets)
    moved.validate()
    # the invalid row's trajectory does not matter
    wild = targets.trajectory.clone()
    wild[1] += 50.0
    other = dataclasses.replace(batch, targets=dataclasses.replace(targets, trajectory=wild))
    torch.manual_seed(0)
    _, a = model.loss(moved, model(moved.inputs))
    torch.manual_seed(0)
    _, b = model.loss(other, model(other.inputs))
    for k in ("imitation", "fm", "traj"):
        torch.testing.assert_close(a[k], b[k])
    # an all-invalid batch: imitation and MoFlow 0
    none = dataclasses.replace(batch, targets=dataclasses.replace(
        targets, trajectory_valid=torch.tensor([False] * 3)))
    _, z = model.loss(none, model(none.inputs))
    assert float(z["imitation"].detach()) == 0.0 and float(z["moflow"].detach()) == 0.0
