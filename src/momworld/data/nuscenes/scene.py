"""One nuScenes scene record -> a momworld `Scene` (tracks, map region, route, commands).

Cameras: each keyframe's CAM_* sample_data (the keyframe images, `filename` relative to the
dataroot, `width` / `height`, its own `timestamp`) with its calibrated_sensor
(`camera_intrinsic`; `rotation` (w, x, y, z) and `translation`: camera -> vehicle frame, the
rear axle) becomes `extra["cameras"]` (`momworld.data.camera_refs`); the pose is moved from the
vehicle frame to the scene's ego point (the LIDAR_TOP origin on the ground, same yaw) by
subtracting the lidar's calibrated (x, y).
"""

from __future__ import annotations

import numpy as np

from momworld.data.camera_refs import (CAMERAS_KEY, camera_entry, pose_matrix,
                                       quaternion_matrix)
from momworld.data.commands import endpoint_commands
from momworld.data.nuscenes.map_reader import read_map_region
from momworld.data.nuscenes.tracks import SceneTracks, scene_tracks
from momworld.data.sampling import STEP_TIMES_KEY
from momworld.data.schema import (AgentTracks, Command, EgoTrack, LightState, MapData, Scene,
                                  SceneMetadata)

__all__ = ["COMMAND_STEPS", "EGO_LENGTH", "EGO_WIDTH", "build_scene", "nuscenes_commands",
           "route_of"]

COMMAND_STEPS = 12  # the 6 s endpoint at 2 Hz (PROTOCOLS.md section 1)
EGO_LENGTH, EGO_WIDTH = 4.084, 1.85  # the ego box of the nuScenes collision metric


def nuscenes_commands(ego: np.ndarray, steps: int = COMMAND_STEPS) -> np.ndarray:
    """(T, 8) ego states -> (T,) `Command` per keyframe: the lateral offset of the last future
    keyframe within `steps` in the current ego frame, 2 m threshold; STRAIGHT at the last
    keyframe (no future), as the peers' converters do with an all-masked future."""
    count = len(ego)
    ends = np.minimum(np.arange(count) + steps, count - 1)  # (T,)
    delta = ego[ends, :2] - ego[:, :2]  # (T, 2) global
    cos, sin = np.cos(ego[:, 2]), np.sin(ego[:, 2])
    local = np.stack([cos * delta[:, 0] + sin * delta[:, 1],
                      -sin * delta[:, 0] + cos * delta[:, 1]], axis=1)  # (T, 2) ego frame
    commands = endpoint_commands(local[:, None, :])
    commands[ends == np.arange(count)] = int(Command.STRAIGHT)
    return commands


def route_of(map_data: MapData, ego: np.ndarray, max_heading: float = np.radians(60)
             ) -> list[str]:
    """Lanes and connectors under the ego, in driving order: per keyframe the nearest
    centreline point whose direction is within `max_heading` of the ego's heading."""
    ways = map_data.lanes + map_data.connectors
    if not ways:
        return []
    points = np.concatenate([w.centerline for w in ways])  # (N, 2)
    owner = np.concatenate([np.full(len(w.centerline), i) for i, w in enumerate(ways)])
    direction = np.concatenate([np.gradient(w.centerline, axis=0) for w in ways])  # (N, 2)
    heading = np.arctan2(direction[:, 1], direction[:, 0])  # (N,)
    dist = np.linalg.norm(ego[:, None, :2] - points[None], axis=-1)  # (T, N)
    turn = np.abs(np.angle(np.exp(1j * (heading[None] - ego[:, None, 2]))))  # (T, N)
    dist[turn > max_heading] = np.inf
    best = dist.argmin(axis=1)  # (T,)
    route: list[str] = []
    for t, k in enumerate(best):
        if np.isfinite(dist[t, k]) and dist[t, k] < 5.0:
            way = ways[owner[k]].id
            if not route or route[-1] != way:
                route.append(way)
    return route


def camera_refs(nusc, tracks: SceneTracks) -> dict | None:
    """`extra["cameras"]` of the scene's keyframes (None when they hold no camera)."""
    frames, any_camera = [], False
    shift = np.eye(4)
    shift[:2, 3] = -np.asarray(tracks.lidar_offset, np.float64)[:2]
    for token in tracks.sample_tokens:
        cams = {}
        for channel, data_token in sorted(nusc.get("sample", token)["data"].items()):
            record = nusc.get("sample_data", data_token)
            calib = nusc.get("calibrated_sensor", record["calibrated_sensor_token"])
            if nusc.get("sensor", calib["sensor_token"])["modality"] != "camera":
                continue
            pose = pose_matrix(quaternion_matrix(calib["rotation"]), calib["translation"])
            cams[channel] = camera_entry(record["filename"], calib["camera_intrinsic"],
                                         shift @ pose, record.get("width"), record.get("height"),
                                         record["timestamp"])
        any_camera |= bool(cams)
        frames.append(cams)
    if not any_camera:
        return None
    return {"root": str(nusc.dataroot), "root_hint": "the nuScenes dataroot", "frames": frames}


def _metadata(scene: dict, location: str, tracks: SceneTracks, split: str,
              polygons: dict) -> SceneMetadata:
    extra = {STEP_TIMES_KEY: np.round(tracks.times, 6).tolist(), "split": split,
             "scene_token": scene["token"], "sample_tokens": tracks.sample_tokens,
             "first_timestamp_us": int(tracks.timestamps_us[0]),
             "ego_reference": "lidar_top", "ego_dynamics": tracks.dynamics,
             "lidar_offset": np.round(tracks.lidar_offset, 4).tolist(),
             "traffic_lights": "unknown", "map_polygons": polygons}
    return SceneMetadata(scene_id=scene["name"], network=location, seed=0, dt=0.5,
                         source="nuscenes", extra=extra)


def build_scene(nusc, nusc_map, scene: dict, split: str) -> Scene:
    """The momworld scene of a nuScenes scene record; `nusc_map` is its location's map."""
    tracks = scene_tracks(nusc, scene)
    map_data, polygons = read_map_region(nusc_map, tracks.ego[:, :2])
    location = nusc.get("log", scene["log_token"])["location"]
    metadata = _metadata(scene, location, tracks, split, polygons)
    cameras = camera_refs(nusc, tracks)
    if cameras is not None:
        metadata.extra[CAMERAS_KEY] = cameras
    agents = AgentTracks(tracks.agents, tracks.valid, tracks.types, tracks.ids)
    # No light states in nuScenes: all GREEN ("no signal known"); metadata says "unknown".
    lights = np.full((len(tracks.times), len(map_data.connectors)), int(LightState.GREEN),
                     np.int64)
    return Scene(metadata=metadata,
                 ego=EgoTrack(tracks.ego, EGO_LENGTH, EGO_WIDTH), agents=agents, map=map_data,
                 light_states=lights, route=route_of(map_data, tracks.ego),
                 commands=nuscenes_commands(tracks.ego))
