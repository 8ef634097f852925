"""One navsim scene (a window of OpenScene frames) -> a momworld `Scene`.

Frames: the filter's history frames (the last one is the current frame, the navsim token)
and its future frames, 0.5 s apart; `metadata.extra["sample_step"]` is the current frame.

Reference point: OpenScene's ego pose is the rear axle (`ego2global`); momworld's scenes
hold box centres, so the ego track is the Pacifica box centre, 1.461 m ahead of the rear
axle along the heading (navsim's `get_pacifica_parameters`: rear axle to front 4.049 m,
to rear 1.127 m), with the velocity of that point (rear-axle velocity plus yaw rate x 1.461 m
sideways); `metadata.extra` records `source_reference: rear_axle` and the offset, so the PDM
scorer's rear-axle option (`metrics/pdm/conventions.py`) describes the logged convention.
Agent boxes: centre = rear axle + R(ego heading) (x, y), heading = ego heading + box yaw,
velocity = R(ego heading) (vx, vy) (zero for the static names: navsim makes them
`StaticObject`s, which have no velocity), as navsim's metric cache builds its tracked objects
(`gt_boxes_oriented_box` and `rotate_vector` by `ego_state.rear_axle`: the frame the PDM
scores are computed in; the lidar extrinsics play no part there).

Cameras: each frame's OpenScene `cams` dict (CAM_F0 ... CAM_B0: `data_path` relative to
navsim's `sensor_blobs/<split>` folder, `sensor2lidar_rotation` / `sensor2lidar_translation`,
`cam_intrinsic`) becomes `extra["cameras"]` (`momworld.data.camera_refs`): the camera pose is
lidar2ego (the frame's `lidar2ego_rotation` quaternion and translation, rear-axle frame)
composed with sensor2lidar, moved 1.461 m back to the box centre. The cams dict carries no
image size: width and height are None (nuPlan's cameras are 1920 x 1080; read the file).
"""

from __future__ import annotations

import numpy as np

from momworld.data.camera_refs import (CAMERAS_KEY, camera_entry, pose_matrix,
                                       quaternion_matrix)
from momworld.data.navsim.logs import LOG_DT, NavsimError, frame_poses
from momworld.data.navsim.map_crop import MapIndex, crop_map, densified
from momworld.data.sampling import STEP_TIMES_KEY
from momworld.data.schema import (AgentTracks, AgentType, Command, EgoTrack, LightState,
                                  MapData, Scene, SceneMetadata)

__all__ = ["CENTRE_OFFSET", "EGO_LENGTH", "EGO_WIDTH", "NAME_TYPES", "build_scene",
           "route_of"]

CENTRE_OFFSET = 1.461  # rear axle -> box centre (m), navsim's Pacifica
EGO_LENGTH, EGO_WIDTH = 5.176, 2.297
NAME_TYPES = {"vehicle": AgentType.VEHICLE, "pedestrian": AgentType.PEDESTRIAN,
              "bicycle": AgentType.BICYCLE}  # everything else (cones, barriers, ...) static


def _rotate(vectors: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(..., 2) vectors rotated by (...) yaw."""
    cos, sin = np.cos(yaw), np.sin(yaw)
    return np.stack([cos * vectors[..., 0] - sin * vectors[..., 1],
                     sin * vectors[..., 0] + cos * vectors[..., 1]], axis=-1)


def _wrap(angle: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * angle))


def ego_states(frames: list[dict], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 8) box-centre `EgoIndex` states and (F, 3) rear-axle poses."""
    rear = frame_poses(frames)
    heading = rear[:, 2]
    yaw_rate = np.gradient(np.unwrap(heading), times) if len(times) > 1 else np.zeros(1)
    dynamic = np.array([np.asarray(f["ego_dynamic_state"], np.float64)[:4] for f in frames])
    local_v = dynamic[:, :2] + np.stack([np.zeros_like(yaw_rate), yaw_rate * CENTRE_OFFSET], 1)
    centre = rear[:, :2] + CENTRE_OFFSET * np.stack([np.cos(heading), np.sin(heading)], 1)
    states = np.concatenate([centre, heading[:, None], _rotate(local_v, heading),
                             _rotate(dynamic[:, 2:4], heading), yaw_rate[:, None]], axis=1)
    return states, rear


def agent_tracks(frames: list[dict], rear: np.ndarray) -> AgentTracks:
    """One column per track token, in order of first appearance."""
    ids: dict[str, int] = {}
    for frame in frames:
        for token in frame["anns"]["track_tokens"]:
            ids.setdefault(str(token), len(ids))
    states = np.zeros((len(frames), len(ids), 7))
    valid = np.zeros((len(frames), len(ids)), bool)
    types = np.full(len(ids), int(AgentType.STATIC), np.int64)
    for t, frame in enumerate(frames):
        anns = frame["anns"]
        if len(anns["gt_boxes"]) == 0:
            continue
        cols = np.array([ids[str(k)] for k in anns["track_tokens"]])
        boxes = np.asarray(anns["gt_boxes"], np.float64).reshape(-1, 7)
        velocity = np.asarray(anns["gt_velocity_3d"], np.float64).reshape(-1, 3)[:, :2]
        yaw = np.full(len(cols), rear[t, 2])
        states[t, cols, :2] = rear[t, :2] + _rotate(boxes[:, :2], yaw)
        states[t, cols, 2] = _wrap(yaw + boxes[:, 6])
        kinds = np.array([int(NAME_TYPES.get(str(n), AgentType.STATIC)) for n in anns["gt_names"]],
                         np.int64)
        moving = (kinds != int(AgentType.STATIC))[:, None]  # navsim: static objects, no velocity
        states[t, cols, 3:5] = np.where(moving, _rotate(velocity, yaw), 0.0)
        states[t, cols, 5:7] = boxes[:, 3:5]
        valid[t, cols] = True
        types[cols] = kinds
    return AgentTracks(states, valid, types, list(ids))


def route_of(map_data: MapData, ego: np.ndarray, max_heading: float = np.radians(60)
             ) -> list[str]:
    """Lanes and connectors under the ego in driving order: per frame the nearest centreline
    point (centrelines at 1 m spacing, within 5 m) whose direction is within `max_heading` of
    the ego heading."""
    ways = map_data.lanes + map_data.connectors
    if not ways:
        return []
    lines = [densified(w.centerline, 1.0) for w in ways]
    points = np.concatenate(lines)  # (N, 2)
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(lines)])
    direction = np.concatenate([np.gradient(p, axis=0) for p in lines])  # (N, 2)
    heading = np.arctan2(direction[:, 1], direction[:, 0])
    dist = np.linalg.norm(ego[:, None, :2] - points[None], axis=-1)  # (F, N)
    dist[np.abs(_wrap(heading[None] - ego[:, None, 2])) > max_heading] = np.inf
    best = dist.argmin(axis=1)
    route: list[str] = []
    for t, k in enumerate(best):
        if dist[t, k] < 5.0 and (not route or route[-1] != ways[owner[k]].id):
            route.append(ways[owner[k]].id)
    return route


def light_states(frames: list[dict], map_data: MapData, known: set[str], log: str
                 ) -> tuple[np.ndarray, list[str]]:
    """(F, C) `LightState` per connector (RED where the log says red, else GREEN) and the ids
    of the connectors with a logged light; a light on an unknown connector is an error."""
    column = map_data.connector_index
    lights = np.full((len(frames), len(column)), int(LightState.GREEN), np.int64)
    signals: set[str] = set()
    for t, frame in enumerate(frames):
        for lane_connector, is_red in frame["traffic_lights"]:
            cid = f"connector-{lane_connector}"
            if cid not in known:
                raise NavsimError(f"{log}: frame {frame['token']} has a traffic light on lane "
                                  f"connector {lane_connector}, which its map does not have")
            signals.add(cid)
            if cid in column and bool(is_red):
                lights[t, column[cid]] = int(LightState.RED)
    return lights, sorted(signals)


def camera_refs(frames: list[dict], log: str) -> dict | None:
    """`extra["cameras"]` of the frames (None when no frame has a camera)."""
    if not any(f.get("cams") for f in frames):
        return None
    per_frame = []
    for frame in frames:
        cams = {}
        if frame.get("cams"):
            try:
                lidar = pose_matrix(quaternion_matrix(frame["lidar2ego_rotation"]),
                                    frame["lidar2ego_translation"])
            except KeyError as exc:
                raise NavsimError(f"{log}: frame {frame['token']} has cameras but no {exc}") \
                    from None
            lidar[0, 3] -= CENTRE_OFFSET  # rear axle -> box centre
            for name, cam in sorted(frame["cams"].items()):
                try:
                    sensor = pose_matrix(cam["sensor2lidar_rotation"],
                                         cam["sensor2lidar_translation"])
                    cams[str(name)] = camera_entry(str(cam["data_path"]), cam["cam_intrinsic"],
                                                   lidar @ sensor,
                                                   timestamp_us=cam.get("timestamp"))
                except (KeyError, TypeError, ValueError) as exc:
                    raise NavsimError(f"{log}: frame {frame['token']} camera {name} has a "
                                      f"missing or bad field ({exc})") from None
        per_frame.append(cams)
    return {"root": None, "root_hint": "navsim sensor_blobs/<split> (OPENSCENE_DATA_ROOT)",
            "frames": per_frame}


def _commands(frames: list[dict]) -> np.ndarray:
    onehot = np.array([np.asarray(f["driving_command"], np.float64).reshape(-1)[:4]
                       for f in frames])
    commands = onehot.argmax(axis=1).astype(np.int64)
    commands[onehot.max(axis=1) <= 0] = int(Command.UNKNOWN)
    return commands


def build_scene(frames: list[dict], index: MapIndex, history: int, log: str) -> Scene:
    """The momworld scene of one window; `log` names the source file in errors."""
    micro = np.array([f["timestamp"] for f in frames], np.int64)
    times = (micro - micro[0]) * 1e-6
    ego, rear = ego_states(frames, times)
    map_data, polygons = crop_map(index, ego[:, :2])
    known = {w.id for w in index.ways}
    lights, signals = light_states(frames, map_data, known, log)
    groups = {f"roadblock-{r}" for r in frames[history - 1]["roadblock_ids"]}
    current = frames[history - 1]
    extra = {STEP_TIMES_KEY: np.round(times, 6).tolist(), "token": str(current["token"]),
             "log_name": str(current["log_name"]), "map_location": str(current["map_location"]),
             "frame_tokens": [str(f["token"]) for f in frames], "sample_step": history - 1,
             # navhard: stage-two scenes name the stage-one scene by its last frame's token
             "final_frame_token": str(frames[-1]["token"]),
             "num_history_frames": history, "num_future_frames": len(frames) - history,
             "first_timestamp_us": int(micro[0]),
             "roadblock_ids": [str(r) for r in current["roadblock_ids"]],
             "route_lanes": sorted(w.id for w in index.ways if w.group in groups),
             "ego_reference": "centre", "source_reference": "rear_axle",
             "rear_axle_to_centre": CENTRE_OFFSET, "traffic_lights": "logged",
             "signal_connectors": signals, "map_polygons": polygons}
    cameras = camera_refs(frames, log)
    if cameras is not None:
        extra[CAMERAS_KEY] = cameras
    metadata = SceneMetadata(scene_id=str(current["token"]), network=extra["map_location"],
                             seed=0, dt=LOG_DT, source="navsim", extra=extra)
    return Scene(metadata=metadata, ego=EgoTrack(ego, EGO_LENGTH, EGO_WIDTH),
                 agents=agent_tracks(frames, rear), map=map_data, light_states=lights,
                 route=route_of(map_data, ego), commands=_commands(frames))
