"""The SUMO driving world: procedural networks, traffic, the expert ego, logged scenes."""

from momworld.data.sumo.conversions import (agent_type_from_vclass, front_to_centre,
                                            heading_to_sumo_angle, light_state_from_char,
                                            light_states_from_string, sumo_angle_to_heading,
                                            turn_from_direction)
from momworld.data.sumo.generate import (GenerateConfig, GenerateError, GenerateSummary,
                                         generate, merge_shards, scene_seed)
from momworld.data.sumo.logger import SceneError, SceneRequest, SumoStartError, log_scene
from momworld.data.sumo.mapping import SumoMap, offset_polyline, read_map
from momworld.data.sumo.networks import (KINDS, NetworkError, NetworkSpec, build_network,
                                         draw_network_specs, user_network_spec)
from momworld.data.sumo.routing import route_commands
from momworld.data.sumo.traffic import NoRouteError, TrafficConfig, choose_ego_route

__all__ = [
    "GenerateConfig", "GenerateError", "GenerateSummary", "generate", "merge_shards",
    "scene_seed", "KINDS", "NetworkError", "NetworkSpec", "NoRouteError", "SceneError", "SceneRequest",
    "SumoMap", "SumoStartError", "TrafficConfig", "agent_type_from_vclass", "build_network",
    "choose_ego_route", "draw_network_specs", "front_to_centre", "heading_to_sumo_angle",
    "light_state_from_char", "light_states_from_string", "log_scene", "offset_polyline",
    "read_map", "route_commands", "sumo_angle_to_heading", "turn_from_direction",
    "user_network_spec",
]
