"""PDM-style scorer (NAVSIM PDMS / EPDMS), the LQR tracker and the PDM-Closed planner."""

from momworld.metrics.pdm.closed import IDMConfig, idm_proposals, pdm_closed_plan
from momworld.metrics.pdm.context import MetricValue
from momworld.metrics.pdm.conventions import DEFAULT_CONVENTION, Convention, ReferencePoint
from momworld.metrics.pdm.pdms import (apply_human_filter, epdms, gaussian_weights, pdms,
                                       two_stage_score)
from momworld.metrics.pdm.scene import PDMScene, build_pdm_scene
from momworld.metrics.pdm.scorer import PDMResult, score_each, score_plans
from momworld.metrics.pdm.tracker import (TrackerConfig, compensate_plans, interpolate_plans,
                                          track_plans)

__all__ = ["DEFAULT_CONVENTION", "Convention", "IDMConfig", "MetricValue", "PDMResult",
           "PDMScene", "ReferencePoint", "TrackerConfig", "apply_human_filter",
           "build_pdm_scene", "compensate_plans", "epdms", "gaussian_weights", "idm_proposals", "interpolate_plans",
           "pdm_closed_plan", "pdms", "score_each", "score_plans", "track_plans",
           "two_stage_score"]
