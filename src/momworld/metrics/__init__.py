"""Metrics: nuScenes-style open-loop (L2, collision, TPC), PDM-style scores, closed-loop."""

from momworld.metrics.ego_box import (YAW_RULES, boxes_overlap, ego_box_corners,
                                      point_in_any_box, waypoint_yaw)
from momworld.metrics.open_loop import (
    AVERAGES,
    COLLISION_RATES,
    CONVENTIONS,
    TPC_CONVENTIONS,
    OpenLoopAccumulator,
    OpenLoopResult,
    collision_per_step,
    evaluate_open_loop,
    horizon_command,
    protocol_step_indices,
)
from momworld.metrics.tables import (OPEN_LOOP_CONVENTIONS, comparison_markdown, open_loop_markdown,
                                     open_loop_rich_table, open_loop_rows)
from momworld.metrics.tpc import aligned_tpc_distances, legacy_tpc_distances, tpc_at_horizon

__all__ = [
    "AVERAGES",
    "COLLISION_RATES",
    "CONVENTIONS",
    "OPEN_LOOP_CONVENTIONS",
    "TPC_CONVENTIONS",
    "YAW_RULES",
    "OpenLoopAccumulator",
    "OpenLoopResult",
    "aligned_tpc_distances",
    "boxes_overlap",
    "collision_per_step",
    "comparison_markdown",
    "ego_box_corners",
    "evaluate_open_loop",
    "horizon_command",
    "legacy_tpc_distances",
    "open_loop_markdown",
    "open_loop_rich_table",
    "open_loop_rows",
    "point_in_any_box",
    "protocol_step_indices",
    "tpc_at_horizon",
    "waypoint_yaw",
]
