"""The paper's planning horizons as small `DataConfig` override sets.

- "6s-2hz":  nuScenes 6 s protocol, 12 waypoints at 0.5 s, 12 world-model steps at 0.5 s.
- "3s-2hz":  nuScenes 3 s protocol, 6 waypoints at 0.5 s, 6 world-model steps at 0.5 s.
- "4s-10hz": NAVSIM, 40 waypoints at 0.1 s, 40 world-model steps at 0.1 s (paper Table
  app_config: planning horizon and LWR horizon 40 steps / 0.1 s).
The history frame stays one planning interval (0.5 s) back in all three.
"""

from __future__ import annotations

from dataclasses import fields, replace

from momworld.data.config import DataConfig

__all__ = ["HORIZON_PRESETS", "data_config"]

HORIZON_PRESETS: dict[str, dict[str, float | int]] = {
    "6s-2hz": dict(num_waypoints=12, waypoint_interval=0.5, rollout_steps=12,
                   rollout_interval=0.5),
    "3s-2hz": dict(num_waypoints=6, waypoint_interval=0.5, rollout_steps=6,
                   rollout_interval=0.5),
    "4s-10hz": dict(num_waypoints=40, waypoint_interval=0.1, rollout_steps=40,
                    rollout_interval=0.1),
}


def data_config(preset: str = "6s-2hz", base: DataConfig | None = None,
                **overrides) -> DataConfig:
    """`base` (default `DataConfig()`) with a horizon preset, then `overrides`, applied."""
    if preset not in HORIZON_PRESETS:
        raise ValueError(f"unknown horizon preset {preset!r}; choose one of "
                         f"{', '.join(HORIZON_PRESETS)}")
    known = {f.name for f in fields(DataConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown DataConfig field(s) {unknown}; known: {sorted(known)}")
    return replace(base or DataConfig(), **{**HORIZON_PRESETS[preset], **overrides})
