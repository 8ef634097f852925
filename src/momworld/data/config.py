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
    perturb: probability that a training sample's ego pose at t is moved sideways and turned
    (`momworld.data.augment.perturbed_scene`, ChauffeurNet-style recovery samples): the
    offset is uniform in +-perturb_lateral metres across the heading, the turn uniform in
    +-perturb_heading degrees; the target future returns to the logged one over
    perturb_return seconds. Samples whose logged ego speed falls below perturb_min_speed
    (m/s) during the return are left as logged (a standing ego cannot steer back).
    perturb_targets: a perturbed sample is the sample's fixed recovery start
    (`momworld.data.augment.recovery_draw`) with the PDM sub-scores of every vocabulary entry
    simulated from that start, read from the recovery target cache (`momworld targets
    --recovery`), instead of a fresh draw whose sub-scores are unknown (masked out of L_bce).
    The sub-score heads then see what an offset start does to each candidate (lane keeping,
    drivable area); without it they are trained at logged, centred starts only.
    perturb_longitudinal: the ego is also shifted along its heading, uniform in +-this many
    metres (0: never), at the logged speed, its future falling back to the logged one over
    perturb_return seconds: closer to a leader than the expert ever was, and what it takes to
    fall back (ChauffeurNet's longitudinal counterpart). Starts whose box would overlap an
    agent are not made.
    """

    mirror: float = 0.0
    perturb: float = 0.0
    perturb_lateral: float = 1.5
    perturb_heading: float = 8.0
    perturb_return: float = 3.0
    perturb_min_speed: float = 2.0
    perturb_targets: bool = False
    perturb_longitudinal: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mirror", "perturb"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"data.augment.{name} must be a probability in [0, 1], "
                                 f"got {getattr(self, name)}")
        if not 0.0 <= self.perturb_lateral <= 5.0:
            raise ValueError(f"data.augment.perturb_lateral must be in [0, 5] m, "
                             f"got {self.perturb_lateral}")
        if not 0.0 <= self.perturb_heading <= 30.0:
            raise ValueError(f"data.augment.perturb_heading must be in [0, 30] deg, "
                             f"got {self.perturb_heading}")
        if not 0.0 <= self.perturb_longitudinal <= 10.0:
            raise ValueError(f"data.augment.perturb_longitudinal must be in [0, 10] m, "
                             f"got {self.perturb_longitudinal}")
        if not self.perturb_return > 0.0:
            raise ValueError(f"data.augment.perturb_return must be positive (s), "
                             f"got {self.perturb_return}")
        if not self.perturb_min_speed > 0.0:
            raise ValueError(f"data.augment.perturb_min_speed must be positive (m/s), "
                             f"got {self.perturb_min_speed}")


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
