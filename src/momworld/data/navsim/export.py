"""A momworld data folder written in the OpenScene / nuPlan layout (for tests and benchmarks).

    OUT/navsim_logs/<split>/<scene id>.pkl    one OpenScene log per scene, 2 Hz frames
    OUT/maps/<location>/momworld/map.gpkg     one nuPlan-style map per network
    OUT/sensor_blobs/<split>/<log>/<CAM>/<token>.jpg   eight small camera images per frame
and with `two_stage` (the navhard layout):
    OUT/navhard_two_stage/synthetic_scene_pickles/<scene token>.pkl   stage-two scenes
    OUT/navhard_two_stage/sensor_blobs/<scene token>/<CAM>_<k>.jpg    their camera images
    OUT/navsim/planning/script/config/common/train_test_split/navhard_two_stage.yaml
        (reactive_all_mapping) and .../scene_filter/navhard_two_stage.yaml (4 + 8 frames,
        every stage-two scene in reactive_synthetic_initial_tokens, as navsim's navhard)
so that `--filters OUT --split navhard_two_stage --synthetic-scenes
OUT/navhard_two_stage/synthetic_scene_pickles` converts it back.

Stage two as navsim builds it (`synthetic.py` for the file format): stage-one scenes are the
4 + 8 frame windows whose current frame is every `TWO_STAGE_EVERY`-th frame ("now") paired with
the window one frame earlier ("previous"); each continues in `len(STAGE_TWO_OFFSETS)` synthetic
scenes that start at its final frame (4 s later) with the ego moved by an offset (metres along
and across its heading: the logged start and moved starts), hold the 4 history frames, and the
following 8 steps as nuPlan `DetectionsTracks` / `TrafficLightStatuses` objects. Camera images
are solid grey JPEGs with a pinhole rig of eight cameras (`NAVSIM_CAMERAS`), calibrated in
`cams` like OpenScene (sensor2lidar, lidar2ego, cam_intrinsic).

The inverse of `convert`'s reading: the ego's rear axle 1.461 m behind the box centre, boxes
and velocities relative to the rear axle and its heading, one-hot driving commands, the
connectors whose light is ever not green listed with `is_red` (yellow is written as not red:
OpenScene stores a boolean). Networks map onto nuPlan's four locations in name order.
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from momworld.data.camera_refs import pose_matrix, quaternion_matrix, solid_jpeg
from momworld.data.conversion import staged_output
from momworld.data.manifest import ManifestError, read_manifest
from momworld.data.navsim.foreign_pickle import Call, Named, dump_foreign
from momworld.data.navsim.gpkg_write import MapIds, write_nuplan_map
from momworld.data.navsim.logs import LOG_DT, NavsimError
from momworld.data.navsim.scene import CENTRE_OFFSET
from momworld.data.sampling import STEP_TIMES_KEY
from momworld.data.scene_io import load_scene
from momworld.data.schema import AgentType, EgoIndex, LightState, Scene

__all__ = ["LOCATIONS", "NAVSIM_CAMERAS", "STAGE_TWO_OFFSETS", "ExportSummary", "export_navsim",
           "navsim_rig", "scene_frames"]

LOCATIONS = ("us-ma-boston", "us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood",
             "sg-one-north")
TYPE_NAMES = {AgentType.VEHICLE: "vehicle", AgentType.PEDESTRIAN: "pedestrian",
              AgentType.BICYCLE: "bicycle", AgentType.STATIC: "generic_object"}
NUPLAN_TYPES = {"vehicle": 0, "pedestrian": 1, "bicycle": 2, "generic_object": 6}
# name, yaw (deg ccw from forward): the eight OpenScene cameras, in the exporter's own layout
NAVSIM_CAMERAS = (("CAM_F0", 0.0), ("CAM_L0", 55.0), ("CAM_L1", 110.0), ("CAM_L2", 150.0),
                  ("CAM_R0", -55.0), ("CAM_R1", -110.0), ("CAM_R2", -150.0), ("CAM_B0", 180.0))
IMAGE_SIZE = (32, 18)  # width, height of the exported images
LIDAR2EGO_T = np.array([1.5, 0.0, 1.8])  # lidar mount in the rear-axle frame (no rotation)
STAGE_TWO_OFFSETS = ((0.0, 0.0), (2.0, 0.0), (0.0, -1.0))
TWO_STAGE_EVERY = 4
TWO_STAGE_HISTORY, TWO_STAGE_FUTURE = 4, 8
_NUPLAN = "nuplan.common.actor_state."


@dataclass
class ExportSummary:
    logs: int
    frames: int
    maps: int
    out: Path

    def line(self) -> str:
        return f"{self.logs} logs ({self.frames} frames at 2 Hz) and {self.maps} maps in {self.out}"


def token(*parts) -> str:
    return hashlib.sha256("/".join(map(str, parts)).encode()).hexdigest()[:16]


def _local(vectors: np.ndarray, yaw: float) -> np.ndarray:
    cos, sin = np.cos(yaw), np.sin(yaw)
    return np.stack([cos * vectors[..., 0] + sin * vectors[..., 1],
                     -sin * vectors[..., 0] + cos * vectors[..., 1]], axis=-1)


def _annotations(scene: Scene, t: int, rear: np.ndarray) -> dict:
    cols = np.flatnonzero(scene.agents.valid[t])
    states = scene.agents.states[t, cols]  # (N, 7)
    xy = _local(states[:, :2] - rear[:2], rear[2])
    boxes = np.zeros((len(cols), 7))
    boxes[:, :2], boxes[:, 3:5], boxes[:, 5] = xy, states[:, 5:7], 1.5
    boxes[:, 6] = np.angle(np.exp(1j * (states[:, 2] - rear[2])))
    velocity = np.zeros((len(cols), 3))
    velocity[:, :2] = _local(states[:, 3:5], rear[2])
    names = np.array([TYPE_NAMES[AgentType(int(scene.agents.types[c]))] for c in cols])
    tracks = [scene.agents.ids[c] for c in cols]
    return {"gt_boxes": boxes, "gt_names": names, "gt_velocity_3d": velocity,
            "track_tokens": tracks, "instance_tokens": list(tracks)}


def _ego(scene: Scene, t: int) -> tuple[np.ndarray, list[float]]:
    """Rear-axle pose (3,) and ego_dynamic_state (vx, vy, ax, ay) in the ego frame."""
    s = scene.ego.states[t]
    h = s[EgoIndex.HEADING]
    rear = np.array([s[0] - CENTRE_OFFSET * np.cos(h), s[1] - CENTRE_OFFSET * np.sin(h), h])
    v = _local(s[EgoIndex.VX: EgoIndex.VY + 1], h) - [0.0, s[EgoIndex.YAW_RATE] * CENTRE_OFFSET]
    a = _local(s[EgoIndex.AX: EgoIndex.AY + 1], h)
    return rear, [float(v[0]), float(v[1]), float(a[0]), float(a[1])]


def navsim_rig() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, K (3, 3), camera -> rear-axle pose (4, 4)) of the exported cameras: 70 deg
    horizontal field of view, 1.6 m up, 1.5 m ahead of the rear axle."""
    from momworld.data.cameras.rig import camera_rotation

    width, height = IMAGE_SIZE
    focal = (width / 2.0) / np.tan(np.radians(35.0))
    k = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
    return [(name, k, pose_matrix(camera_rotation(np.radians(yaw)), [1.5, 0.0, 1.6]))
            for name, yaw in NAVSIM_CAMERAS]


def _cams(folder: str) -> dict:
    """A frame's OpenScene `cams` dict: files `folder/<CAM>.jpg` relative to sensor_blobs."""
    lidar = pose_matrix(np.eye(3), LIDAR2EGO_T)
    out = {}
    for name, k, cam_to_rear in navsim_rig():
        sensor = np.linalg.inv(lidar) @ cam_to_rear  # camera -> lidar
        out[name] = {"data_path": f"{folder}/{name}.jpg", "sensor2lidar_rotation": sensor[:3, :3],
                     "sensor2lidar_translation": sensor[:3, 3], "cam_intrinsic": k,
                     "distortion": np.zeros(5)}
    return out


def scene_frames(scene: Scene, ids: MapIds, location: str, start_us: int) -> list[dict]:
    """The 2 Hz OpenScene frames of one scene."""
    stride = max(1, int(round(LOG_DT / scene.dt)))
    steps = np.arange(0, scene.num_steps, stride)
    times = scene.metadata.extra.get(STEP_TIMES_KEY)
    times = np.asarray(times, np.float64) if times is not None else np.arange(
        scene.num_steps) * scene.dt
    name = scene.metadata.scene_id
    signals = np.flatnonzero((scene.light_states != int(LightState.GREEN)).any(axis=0))
    groups = {**{k: ids.lane_group[k] for k in ids.lane_group},
              **{k: ids.connector_group[k] for k in ids.connector_group}}
    route = list(dict.fromkeys(str(groups[r]) for r in scene.route if r in groups))
    frames = []
    for k, t in enumerate(steps):
        rear, dynamic = _ego(scene, t)
        command = np.zeros(4, np.int64)
        command[int(scene.commands[t])] = 1
        lights = [(str(ids.connector[scene.map.connectors[c].id]),
                   bool(scene.light_states[t, c] == int(LightState.RED))) for c in signals]
        frames.append({
            "token": token(name, int(t)), "frame_idx": k, "log_name": name,
            "timestamp": int(start_us + round(times[t] * 1e6)),
            "log_token": token("log", name), "scene_token": token("scene", name),
            "scene_name": name, "map_location": location, "vehicle_name": "momworld",
            "roadblock_ids": route, "traffic_lights": lights, "driving_command": command,
            "ego2global_translation": np.array([rear[0], rear[1], 0.0]),
            "ego2global_rotation": np.array([np.cos(rear[2] / 2), 0.0, 0.0,
                                             np.sin(rear[2] / 2)]),
            "ego_dynamic_state": dynamic, "anns": _annotations(scene, t, rear),
            "lidar2ego_translation": LIDAR2EGO_T.copy(),
            "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]),
            "cams": _cams(f"{name}/{token(name, int(t))}"), "lidar_path": ""})
    for a, b in zip(frames, frames[1:]):
        a["sample_next"], b["sample_prev"] = b["token"], a["token"]
    return frames


def export_navsim(data: Path, out: Path, split: str = "trainval", two_stage: bool = False
                  ) -> ExportSummary:
    """Write `data`'s scenes under `out` (must not exist or be empty) in the OpenScene layout;
    `two_stage` adds navhard's stage-two layout (see the module docstring)."""
    try:
        manifest = read_manifest(data)
    except ManifestError as exc:
        raise NavsimError(str(exc)) from None
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise NavsimError(f"--out {out}: exists and is not an empty folder")
    networks = sorted({e.network for e in manifest.scenes})
    if len(networks) > len(LOCATIONS):
        raise NavsimError(f"{data}: {len(networks)} networks, nuPlan has {len(LOCATIONS)} "
                          "locations")
    locations = dict(zip(networks, LOCATIONS))
    with staged_output(out, NavsimError) as staging:
        frames = _write_all(Path(data), manifest, locations, staging, split, two_stage)
    return ExportSummary(len(manifest.scenes), frames, len(networks), out)


def _write_images(folder: Path, frames: list[dict]) -> None:
    width, height = IMAGE_SIZE
    for frame in frames:
        for k, cam in enumerate(frame["cams"].values()):
            path = folder / cam["data_path"]
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(solid_jpeg(width, height, 60 + 20 * k))


def _write_all(data: Path, manifest, locations: dict, root: Path, split: str,
               two_stage: bool = False) -> int:
    ids: dict[str, MapIds] = {}
    logs = root / "navsim_logs" / split
    logs.mkdir(parents=True)
    count = 0
    mapping: list = []
    for k, entry in enumerate(sorted(manifest.scenes, key=lambda e: e.scene_id)):
        scene = load_scene(data / entry.file)
        location = locations[entry.network]
        if location not in ids:
            folder = root / "maps" / location / "momworld"
            folder.mkdir(parents=True)
            ids[location] = write_nuplan_map(scene.map, folder / "map.gpkg")
        frames = scene_frames(scene, ids[location], location, 1_620_000_000_000_000 +
                              k * 10**9)
        with open(logs / f"{entry.scene_id}.pkl", "wb") as handle:
            pickle.dump(frames, handle, protocol=pickle.HIGHEST_PROTOCOL)
        _write_images(root / "sensor_blobs" / split, frames)
        count += len(frames)
        if two_stage:
            mapping += _stage_two(scene, frames, root / "navhard_two_stage")
    if two_stage:
        _write_two_stage_filters(root, mapping, sorted(e.scene_id for e in manifest.scenes))
    return count


def _moved_rear(frame: dict, offset) -> np.ndarray:
    """The frame's rear-axle pose (3,) moved by `offset` along / across its heading."""
    x, y = frame["ego2global_translation"][:2]
    w, z = frame["ego2global_rotation"][0], frame["ego2global_rotation"][3]
    h = 2.0 * np.arctan2(z, w)
    return np.array([x + offset[0] * np.cos(h) - offset[1] * np.sin(h),
                     y + offset[0] * np.sin(h) + offset[1] * np.cos(h), h])


def _nuplan_agent(row: np.ndarray, track: str, name: str, stamp: int) -> Named:
    centre = Named(_NUPLAN + "state_representation", "StateSE2",
                   (None, {"x": float(row[0]), "y": float(row[1]), "heading": float(row[2])}))
    box = Named(_NUPLAN + "oriented_box", "OrientedBox",
                {"_center": centre, "_length": float(row[5]), "_width": float(row[6]),
                 "_height": 1.5})
    velocity = Named(_NUPLAN + "state_representation", "StateVector2D",
                     (None, {"_x": float(row[3]), "_y": float(row[4]),
                             "_array": np.array(row[3:5], np.float64)}))
    metadata = Named(_NUPLAN + "scene_object", "SceneObjectMetadata",
                     {"timestamp_us": stamp, "token": track, "track_id": None,
                      "track_token": track, "category_name": name})
    kind = Call(_NUPLAN + "tracked_objects_types", "TrackedObjectType",
                (NUPLAN_TYPES.get(name, 6),))
    return Named(_NUPLAN + "agent", "Agent",
                 {"_box": box, "_velocity": velocity, "_metadata": metadata,
                  "_tracked_object_type": kind, "_angular_velocity": None,
                  "instance_token": None, "_predictions": None, "_past_trajectory": None})


def _global_agents(frame: dict) -> tuple[np.ndarray, list[str], list[str]]:
    """A log frame's boxes back in the map frame: (N, 7) x, y, heading, vx, vy, l, w."""
    rear = _moved_rear(frame, (0.0, 0.0))
    anns = frame["anns"]
    boxes = np.asarray(anns["gt_boxes"], np.float64).reshape(-1, 7)
    vel = np.asarray(anns["gt_velocity_3d"], np.float64).reshape(-1, 3)
    cos, sin = np.cos(rear[2]), np.sin(rear[2])
    rot = lambda v: np.stack([cos * v[:, 0] - sin * v[:, 1], sin * v[:, 0] + cos * v[:, 1]], 1)  # noqa: E731
    rows = np.concatenate([rear[:2] + rot(boxes[:, :2]),
                           (rear[2] + boxes[:, 6:7] + np.pi) % (2 * np.pi) - np.pi,
                           rot(vel[:, :2]), boxes[:, 3:5]], axis=1)
    return rows, [str(t) for t in anns["track_tokens"]], [str(n) for n in anns["gt_names"]]


def _synthetic_frame(frame: dict, rear: np.ndarray, folder: str) -> dict:
    """A log frame seen from a moved ego (`rear`): navsim's saved Frame fields."""
    rows, tracks, names = _global_agents(frame)
    cos, sin = np.cos(rear[2]), np.sin(rear[2])
    d = rows[:, :2] - rear[:2]
    boxes = np.zeros((len(rows), 7))
    boxes[:, 0], boxes[:, 1] = cos * d[:, 0] + sin * d[:, 1], -sin * d[:, 0] + cos * d[:, 1]
    boxes[:, 3:5], boxes[:, 5] = rows[:, 5:7], 1.5
    boxes[:, 6] = np.angle(np.exp(1j * (rows[:, 2] - rear[2])))
    velocity = np.zeros((len(rows), 3))
    velocity[:, 0] = cos * rows[:, 3] + sin * rows[:, 4]
    velocity[:, 1] = -sin * rows[:, 3] + cos * rows[:, 4]
    dynamic = np.asarray(frame["ego_dynamic_state"], np.float64)
    cams = {name.lower(): {**cam, "data_path": f"{folder}/{name}.jpg"}
            for name, cam in frame["cams"].items()}
    return {"token": frame["token"], "timestamp": frame["timestamp"],
            "roadblock_ids": list(frame["roadblock_ids"]),
            "traffic_lights": list(frame["traffic_lights"]),
            "annotations": {"boxes": boxes, "names": list(names), "velocity_3d": velocity,
                            "instance_tokens": list(tracks), "track_tokens": list(tracks)},
            "ego_status": {"ego_pose": rear.copy(), "ego_velocity": dynamic[:2].astype(np.float32),
                           "ego_acceleration": dynamic[2:4].astype(np.float32),
                           "driving_command": np.asarray(frame["driving_command"]),
                           "in_global_frame": True},
            "lidar_path": None, "camera_dict": cams}


def _synthetic_scene(frames: list[dict], end: int, offset, origin: tuple[str, str]) -> dict:
    """The stage-two scene starting at frame `end` (history frames end - 3 .. end) with the ego
    moved by `offset`; `origin` = (final frame token, initial token) of its stage-one scene."""
    rear = _moved_rear(frames[end], offset)
    scene_token = hashlib.sha256(f"synthetic/{frames[end]['token']}/{offset}".encode()
                                 ).hexdigest()[:17]  # 17 hex digits, like navsim's
    history = []
    for k in range(end - TWO_STAGE_HISTORY + 1, end + 1):
        step = _moved_rear(frames[k], (0.0, 0.0))
        shift = rear[:2] - _moved_rear(frames[end], (0.0, 0.0))[:2]  # the same move throughout
        pose = np.array([step[0] + shift[0], step[1] + shift[1], step[2]])
        history.append(_synthetic_frame(frames[k], pose, f"{scene_token}/{k - end + 3}"))
    history[-1]["token"] = scene_token  # the synthetic current frame is its own token
    detections, lights = [], []
    for k in range(end + 1, min(end + 1 + TWO_STAGE_FUTURE, len(frames))):
        rows, tracks, names = _global_agents(frames[k])
        objects = [_nuplan_agent(r, t, n, frames[k]["timestamp"])
                   for r, t, n in zip(rows, tracks, names)]
        detections.append(Named("nuplan.planning.simulation.observation.observation_type",
                                "DetectionsTracks", {"tracked_objects": Named(
                                    _NUPLAN + "tracked_objects", "TrackedObjects",
                                    {"tracked_objects": objects})}))
        lights.append(Named("nuplan.common.maps.maps_datatypes", "TrafficLightStatuses", {
            "traffic_lights": [Named("nuplan.common.maps.maps_datatypes",
                                     "TrafficLightStatusData", {
                                         "status": Call("nuplan.common.maps.maps_datatypes",
                                                        "TrafficLightStatusType",
                                                        (2 if red else 0,)),
                                         "lane_connector_id": int(c),
                                         "timestamp": frames[k]["timestamp"]})
                               for c, red in frames[k]["traffic_lights"]]}))
    metadata = {"log_name": frames[end]["log_name"], "scene_token": scene_token,
                "map_name": frames[end]["map_location"], "initial_token": scene_token,
                "num_history_frames": TWO_STAGE_HISTORY, "num_future_frames": 0,
                "corresponding_original_scene": origin[0],
                "corresponding_original_initial_token": origin[1]}
    return {"scene_metadata": metadata, "frames": history,
            "extended_traffic_light_data": lights, "extended_detections_tracks": detections}


def _stage_two(scene: Scene, frames: list[dict], folder: Path) -> list:
    """Stage-two scenes of one log, written; its `reactive_all_mapping` entries."""
    pickles = folder / "synthetic_scene_pickles"
    pickles.mkdir(parents=True, exist_ok=True)
    size = TWO_STAGE_HISTORY + TWO_STAGE_FUTURE
    entries = []
    # the stage-two scenes of `now` end 4 s after its final frame: a whole extended future
    for now in range(TWO_STAGE_HISTORY, len(frames) - size - TWO_STAGE_FUTURE + TWO_STAGE_HISTORY,
                     TWO_STAGE_EVERY):
        if not frames[now]["roadblock_ids"] or not frames[now - 1]["roadblock_ids"]:
            continue
        pairs = []
        for offset in STAGE_TWO_OFFSETS:
            pair = []
            for current in (now, now - 1):
                end = current + TWO_STAGE_FUTURE
                data = _synthetic_scene(frames, end, offset,
                                        (frames[end]["token"], frames[current]["token"]))
                name = data["scene_metadata"]["scene_token"]
                (pickles / f"{name}.pkl").write_bytes(dump_foreign(data))
                images = [{"cams": {n.upper(): c for n, c in f["camera_dict"].items()}}
                          for f in data["frames"]]
                _write_images(folder / "sensor_blobs", images)
                pair.append(name)
            pairs.append(pair)
        entries.append([frames[now]["token"], frames[now - 1]["token"], pairs])
    return entries


def _write_two_stage_filters(root: Path, mapping: list, logs: list[str]) -> None:
    import yaml

    split = root / "navsim/planning/script/config/common/train_test_split"
    (split / "scene_filter").mkdir(parents=True)
    tokens = sorted({t for now, previous, _ in mapping for t in (now, previous)})
    # navsim's navhard_two_stage.yaml lists every stage-two scene of its mapping as reactive
    reactive = sorted({t for _, _, pairs in mapping for pair in pairs for t in pair})
    (split / "scene_filter" / "navhard_two_stage.yaml").write_text(yaml.safe_dump({
        "_target_": "navsim.common.dataclasses.SceneFilter", "_convert_": "all",
        "num_history_frames": TWO_STAGE_HISTORY, "num_future_frames": TWO_STAGE_FUTURE,
        "frame_interval": 1, "has_route": True, "max_scenes": None,
        "include_synthetic_scenes": True, "log_names": logs, "tokens": tokens,
        "reactive_synthetic_initial_tokens": reactive}, sort_keys=False))
    (split / "navhard_two_stage.yaml").write_text(yaml.safe_dump({
        "defaults": [{"scene_filter": "navhard_two_stage"}], "data_split": "test",
        "reactive_all_mapping": mapping}, sort_keys=False))
