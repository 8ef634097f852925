"""Sample-building configuration: horizons, slots, radii. Frozen; checked on construction."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["AugmentConfig", "DataConfig"]


@dataclass(frozen=True)
class AugmentConfig:
    """Training-sample augmentation (applied to the training split only, never evaluated).

    mirror: probability that a training sample is mirrored left-right with its map
    (`momworld.data.augment.mirror_sample`: y, headings, lateral velocities, yaw rate, the
    left / right route commands; right-hand traffic becomes left-hand traffic).
    """

    mirror: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.mirror <= 1.0:
            raise ValueError(f"data.augment.mirror must be a probability in [0, 1], "
                             f"got {self.mirror}")


@dataclass(frozen=True)
class DataConfig:
    """How scenes become samples (all times in seconds, distances in metres).

    num_waypoints (T) at waypoint_interval: the planned/expert trajectory.
    rollout_steps (H) at rollout_interval: the world model's future steps (future targets).
    history_interval: distance to the history frame t-1 (one planning interval).
    sample_interval: spacing of planning times inside a log.
    """

    num_waypoints: int = 12
    waypoint_interval: float = 0.5
    rollout_steps: int = 12
    rollout_interval: float = 0.5
    history_interval: float = 0.5
    sample_interval: float = 0.5
    max_agents: int = 30
    max_eval_boxes: int = 64
    agent_radius: float = 60.0
    map_radius: float = 60.0
    max_polylines: int = 64
    points_per_polyline: int = 20
    val_fraction: float = 0.25
    # network kinds (name prefix: grid, spider, random, user...) kept out of both the training
    # and the validation split: split "heldout" holds them (a family never trained on)
    heldout_kinds: tuple[str, ...] = ()
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        for name in ("num_waypoints", "rollout_steps", "max_agents", "max_polylines",
                     "points_per_polyline", "max_eval_boxes"):
            if getattr(self, name) < 1:
                raise ValueError(f"data.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("waypoint_interval", "rollout_interval", "history_interval",
                     "sample_interval", "agent_radius", "map_radius"):
            if getattr(self, name) <= 0:
                raise ValueError(f"data.{name} must be positive, got {getattr(self, name)}")
        if self.points_per_polyline < 2:
            raise ValueError("data.points_per_polyline must be >= 2")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"data.val_fraction must be in [0, 1), got {self.val_fraction}")
        bad = [k for k in self.heldout_kinds if not k or "-" in k]
        if bad:
            raise ValueError(f"data.heldout_kinds: {bad[0]!r} is not a network kind (the "
                             "first part of a network's name, e.g. random)")

    @property
    def horizon(self) -> float:
        """Planning horizon in seconds (T x waypoint_interval)."""
        return self.num_waypoints * self.waypoint_interval

    @property
    def future_seconds(self) -> float:
        """How much log a sample needs after t."""
        return max(self.horizon, self.rollout_steps * self.rollout_interval)
