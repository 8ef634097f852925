"""Input checks with errors that name the bad field and the config key it disagrees with."""

from __future__ import annotations

import torch

from momworld.data.batch import BatchError, PlannerInputs, PlanningTargets

__all__ = ["ModelInputError", "check_inputs", "check_targets", "check_vocabulary"]


class ModelInputError(BatchError):
    """A batch, vocabulary or checkpoint does not fit the model's configuration."""


def check_vocabulary(vocab: torch.Tensor, config) -> None:
    """vocab must be a finite (N, T, 3) tensor with T = data.num_waypoints and
    N = model.scorer.num_candidates."""
    if not isinstance(vocab, torch.Tensor):
        raise ModelInputError(f"vocab: expected a torch.Tensor, got {type(vocab).__name__}")
    if vocab.dim() != 3 or vocab.shape[-1] != 3:
        raise ModelInputError(f"vocab: expected shape (N, T, 3), got {tuple(vocab.shape)}")
    n, t, _ = vocab.shape
    if t != config.data.num_waypoints:
        raise ModelInputError(f"vocab: {t} waypoints per candidate, but data.num_waypoints is "
                              f"{config.data.num_waypoints}; use a vocabulary built for this "
                              "preset")
    if n != config.model.scorer.num_candidates:
        raise ModelInputError(f"vocab: {n} candidates, but model.scorer.num_candidates is "
                              f"{config.model.scorer.num_candidates}; set "
                              f"model.scorer.num_candidates={n} or use another vocabulary")
    if not bool(torch.isfinite(vocab).all()):
        raise ModelInputError("vocab: contains NaN or inf")


def _dim(name: str, got: int, key: str, want: int) -> None:
    if got != want:
        raise ModelInputError(f"{name}: size {got}, but {key} is {want}")


def check_inputs(inputs: PlannerInputs, config) -> None:
    """Shapes, finiteness and slot counts of the planner's inputs (a history that is the
    current observation itself, as the streaming planner passes it, is checked once)."""
    same = inputs.history is inputs.current
    if same:
        inputs.current.validate("inputs.current")
        if tuple(inputs.history_valid.shape) != (inputs.current.lead_shape[0],):
            raise ModelInputError("inputs.history_valid: expected shape "
                                  f"{(inputs.current.lead_shape[0],)}, got "
                                  f"{tuple(inputs.history_valid.shape)}")
    else:
        inputs.validate()
    d = config.data
    pairs = [("inputs.current", inputs.current)] + ([] if same else
                                                    [("inputs.history", inputs.history)])
    for name, obs in pairs:
        if len(obs.lead_shape) != 1:
            raise ModelInputError(f"{name}: expected leading dims (B,), got {obs.lead_shape}")
        _dim(f"{name}.agents (slots)", obs.agents.shape[1], "data.max_agents", d.max_agents)
        _dim(f"{name}.map_points (polylines)", obs.map_points.shape[1], "data.max_polylines",
             d.max_polylines)
        _dim(f"{name}.map_points (points)", obs.map_points.shape[2], "data.points_per_polyline",
             d.points_per_polyline)
    if inputs.history.lead_shape != inputs.current.lead_shape:
        raise ModelInputError("inputs.history: batch size differs from inputs.current")
    v = inputs.history_valid
    if not bool(((v == 0) | (v == 1)).all()):
        raise ModelInputError("inputs.history_valid: values must be 0 or 1")


def check_targets(targets: PlanningTargets | None, config) -> None:
    if targets is None:
        raise BatchError("the training loss needs targets, and this batch has none "
                         "(target-free samples, no logged future: they can only be planned)")
    targets.validate()
    d, m = config.data, config.model
    _dim("targets.trajectory (waypoints)", targets.trajectory.shape[1], "data.num_waypoints",
         d.num_waypoints)
    _dim("targets.future_ego (steps)", targets.future_ego.shape[1], "data.rollout_steps",
         d.rollout_steps)
    _dim("targets.future_agents (slots)", targets.future_agents.shape[2], "data.max_agents",
         d.max_agents)
    if targets.candidate_scores is not None:
        _dim("targets.candidate_scores (candidates)", targets.candidate_scores.shape[1],
             "model.scorer.num_candidates", m.scorer.num_candidates)
