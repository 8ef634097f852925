"""Random but valid inputs of the right shapes: for benchmarks, smoke runs and tests.

`example_batch` draws a `Batch` matching `DataConfig`'s slots and horizons; `arc_vocabulary`
builds a vocabulary of constant-speed, constant-curvature arcs (N, T, 3).
"""

from __future__ import annotations



import torch

from momworld.data.batch import (Batch, EgoStatusIndex, MapAttrIndex, Observation,
                                 PlannerInputs, PlanningTargets, SampleMeta)
from momworld.data.config import DataConfig

__all__ = ["arc_vocabulary", "example_batch", "example_observation"]


def arc_vocabulary(num_candidates: int, num_waypoints: int, interval: float,
                   seed: int = 0) -> torch.Tensor:
    """(N, T, 3) arcs: speed in [0, 15] m/s, yaw rate in [-0.5, 0.5] rad/s."""
    g = torch.Generator().manual_seed(seed)
    speed = torch.rand(num_candidates, 1, generator=g) * 15.0
    yaw_rate = (torch.rand(num_candidates, 1, generator=g) - 0.5)
    t = torch.arange(1, num_waypoints + 1, dtype=torch.float32)[None] * interval  # (1, T)
    heading = yaw_rate * t
    safe = torch.where(yaw_rate.abs() < 1e-4, torch.full_like(yaw_rate, 1e-4), yaw_rate)
    x = torch.where(yaw_rate.abs() < 1e-4, speed * t, speed / safe * torch.sin(heading))
    y = torch.where(yaw_rate.abs() < 1e-4, torch.zeros_like(t.expand_as(x)),
                    speed / safe * (1 - torch.cos(heading)))
    return torch.stack([x, y, heading], dim=-1)


def example_observation(cfg: DataConfig, lead: tuple[int, ...], g: torch.Generator
                        ) -> Observation:
    a, lines, p = cfg.max_agents, cfg.max_polylines, cfg.points_per_polyline
    agents = torch.randn(*lead, a, 7, generator=g) * torch.tensor([20, 8, 1, 5, 1, 0, 0.])
    agents[..., 5:7] = torch.tensor([4.5, 1.9])
    start = torch.randn(*lead, lines, 1, 2, generator=g) * 20.0
    along = torch.linspace(0, 30, p).view(1, p, 1) * torch.tensor([1.0, 0.0])
    attrs = torch.zeros(*lead, lines, len(MapAttrIndex))
    attrs[..., MapAttrIndex.ON_ROUTE] = (torch.rand(*lead, lines, generator=g) > 0.5).float()
    light = torch.randint(0, 3, (*lead, lines), generator=g)
    attrs[..., MapAttrIndex.LIGHT_GREEN] = (light == 0).float()
    attrs[..., MapAttrIndex.LIGHT_RED] = (light == 2).float()
    attrs[..., MapAttrIndex.SPEED_LIMIT] = 13.9
    attrs[..., MapAttrIndex.WIDTH] = 3.5
    return Observation(
        agents=agents,
        agent_types=torch.randint(0, 4, (*lead, a), generator=g),
        agent_mask=torch.rand(*lead, a, generator=g) > 0.3,
        map_points=start + along,
        map_attrs=attrs,
        map_mask=torch.rand(*lead, lines, generator=g) > 0.2,
        ego_status=torch.randn(*lead, len(EgoStatusIndex), generator=g),
        command=torch.randint(0, 4, lead, generator=g),
    )


def example_batch(cfg: DataConfig, batch_size: int = 2, num_candidates: int | None = None,
                  seed: int = 0) -> Batch:
    """A random valid `Batch`; candidate_scores (B, N, 7) when `num_candidates` is given."""
    g = torch.Generator().manual_seed(seed)
    b, h, t, a = batch_size, cfg.rollout_steps, cfg.num_waypoints, cfg.max_agents
    current = example_observation(cfg, (b,), g)
    history = example_observation(cfg, (b,), g)
    valid = (torch.rand(b, generator=g) > 0.3).float()
    steps = torch.arange(1, t + 1).float() * cfg.waypoint_interval
    speed = 5.0 + 5.0 * torch.rand(b, 1, generator=g)
    curve = (torch.rand(b, 1, generator=g) - 0.5) * 0.2
    traj = torch.stack([speed * steps, 0.5 * curve * (speed * steps) ** 2 / 10.0,
                        curve * steps], dim=-1)  # (B, T, 3)
    scores = None
    if num_candidates is not None:
        scores = torch.randint(0, 3, (b, num_candidates, 7), generator=g).float() / 2.0
    e = cfg.max_eval_boxes
    targets = PlanningTargets(
        trajectory=traj,
        future_observations=example_observation(cfg, (b, h), g),
        future_ego=torch.randn(b, h, 4, generator=g) * torch.tensor([10, 2, 0.2, 3.0]),
        future_agents=torch.randn(b, h, a, 5, generator=g) * 5.0,
        future_presence=(torch.rand(b, h, a, generator=g) > 0.4).float(),
        eval_boxes=torch.randn(b, t, e, 5, generator=g).abs() + 1.0,
        eval_boxes_mask=torch.rand(b, t, e, generator=g) > 0.5,
        candidate_scores=scores,
    )
    meta = SampleMeta(scene_index=torch.arange(b), time_index=torch.zeros(b, dtype=torch.long),
                      ego_pose=torch.zeros(b, 3, dtype=torch.float64),
                      scene_ids=[f"example-{i}" for i in range(b)])
    return Batch(PlannerInputs(current, history, valid), targets, meta)



