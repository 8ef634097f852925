"""`momworld export nuscenes`: a momworld data folder written in the nuScenes table layout.

For tests and benchmarks of the converter without the real download. Each scene is cut to
2 Hz keyframes; each keyframe gets one LIDAR_TOP sample_data with its ego_pose (the rear axle,
`LIDAR_OFFSET` behind the momworld ego point, so that converting back gives that point) and one
sample_annotation per agent present; the ego's velocities go to CAN bus `pose` messages at
every source step; with cameras, one CAM_* sample_data per keyframe and camera of the data
folder's rig (its own ego_pose, a small solid JPEG, the rig's intrinsics and extrinsics moved to
the vehicle frame). Networks become the nuScenes locations in order (the
devkit knows only those four names) with a map-expansion JSON each and a 1 x 1 raster; scene
names are official split names (every fifth scene a validation one, and one of any two or
more), so the official splits apply. Table tokens are hashes of what they name
(deterministic); map tokens are momworld ids. The folder is written beside OUT and renamed
into place: never half-written.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from momworld.data.camera_refs import solid_jpeg
from momworld.data.conversion import staged_output
from momworld.data.manifest import ManifestError, read_manifest
from momworld.data.nuscenes.can_bus import pose_message, rear_axle_motion
from momworld.data.nuscenes.expansion import expansion_json
from momworld.data.nuscenes.tables import NuScenesError
from momworld.data.scene_io import load_scene
from momworld.data.schema import AgentIndex, AgentType, EgoIndex, Scene

__all__ = ["CATEGORIES", "LIDAR_OFFSET", "ExportError", "ExportSummary", "export_nuscenes",
           "token"]

LOCATIONS = ("boston-seaport", "singapore-onenorth", "singapore-queenstown",
             "singapore-hollandvillage")
LIDAR_OFFSET = (0.943713, 0.0, 1.84023)  # LIDAR_TOP in the vehicle frame (nuScenes' car)
CATEGORIES = {AgentType.VEHICLE: "vehicle.car", AgentType.PEDESTRIAN: "human.pedestrian.adult",
              AgentType.BICYCLE: "vehicle.bicycle", AgentType.STATIC: "movable_object.barrier"}
_HEIGHT = {AgentType.VEHICLE: 1.6, AgentType.PEDESTRIAN: 1.75, AgentType.BICYCLE: 1.3,
           AgentType.STATIC: 1.0}
_SPLIT_KEYS = {"v1.0-mini": ("mini_train", "mini_val"), "v1.0-trainval": ("train", "val")}


class ExportError(NuScenesError):
    """Bad export input (one line)."""


@dataclass
class ExportSummary:
    scenes: int
    keyframes: int
    annotations: int
    out: Path

    def line(self) -> str:
        return (f"{self.scenes} scenes, {self.keyframes} keyframes, {self.annotations} "
                f"annotations written to {self.out} in the nuScenes layout")


def token(*parts) -> str:
    """A 32-hex token naming `parts` (deterministic)."""
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


def _quaternion(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _rotation_quaternion(rotation: np.ndarray) -> list[float]:
    """(3, 3) rotation -> (w, x, y, z), through pyquaternion (the devkit's own)."""
    from pyquaternion import Quaternion

    q = Quaternion(matrix=np.asarray(rotation, np.float64), atol=1e-6)
    return [float(q.w), float(q.x), float(q.y), float(q.z)]


def _chain(records: list[dict]) -> None:
    for a, b in zip(records[:-1], records[1:]):
        a["next"], b["prev"] = b["token"], a["token"]


class _Tables:
    def __init__(self, rig=None) -> None:
        self.rig = rig
        self.images: dict[str, bytes] = {}  # file -> JPEG bytes
        self.t: dict[str, list] = {name: [] for name in (
            "scene", "sample", "sample_data", "ego_pose", "sample_annotation", "instance", "log",
            "map", "calibrated_sensor", "sensor")}
        self.sensor = token("sensor", "LIDAR_TOP")
        self.calib = token("calibrated_sensor", "LIDAR_TOP")
        self.t["sensor"].append({"token": self.sensor, "channel": "LIDAR_TOP",
                                 "modality": "lidar"})
        self.t["calibrated_sensor"].append({
            "token": self.calib, "sensor_token": self.sensor, "translation": list(LIDAR_OFFSET),
            "rotation": _quaternion(-np.pi / 2), "camera_intrinsic": []})
        for camera in rig.cameras if rig is not None else ():
            sensor = token("sensor", camera.name)
            self.t["sensor"].append({"token": sensor, "channel": camera.name,
                                     "modality": "camera"})
            pose = np.array(camera.cam_to_ego, np.float64)
            self.t["calibrated_sensor"].append({
                "token": token("calibrated_sensor", camera.name), "sensor_token": sensor,
                "translation": [float(pose[0, 3] + LIDAR_OFFSET[0]),
                                float(pose[1, 3] + LIDAR_OFFSET[1]), float(pose[2, 3])],
                "rotation": _rotation_quaternion(pose[:3, :3]),
                "camera_intrinsic": np.asarray(camera.intrinsics, float).tolist()})

    def cameras(self, name: str, k: int, sample: str, stamp: int, pose: dict) -> list[dict]:
        """The keyframe's CAM_* sample_data records (and their images, solid grey)."""
        records = []
        for i, camera in enumerate(self.rig.cameras if self.rig is not None else ()):
            own = {**pose, "token": token(name, "ego_pose", camera.name, k)}
            self.t["ego_pose"].append(own)
            file = f"samples/{camera.name}/{name}__{camera.name}__{k}.jpg"
            self.images[file] = solid_jpeg(camera.width, camera.height, 60 + 25 * i)
            records.append({"token": token(name, "sample_data", camera.name, k),
                            "sample_token": sample, "ego_pose_token": own["token"],
                            "calibrated_sensor_token": token("calibrated_sensor", camera.name),
                            "timestamp": stamp, "fileformat": "jpg", "is_key_frame": True,
                            "height": camera.height, "width": camera.width, "prev": "",
                            "next": "", "filename": file})
        return records

    def keyframes(self, name: str, scene: Scene, steps: np.ndarray, start_us: int) -> list[str]:
        ego = scene.ego.states
        samples, datas = [], []
        cams: dict[str, list] = {}
        for k, t in enumerate(steps):
            stamp = start_us + int(round(float(t) * scene.dt * 1e6))
            sample = token(name, "sample", k)
            yaw = float(ego[t, EgoIndex.HEADING])
            rear = ego[t, :2] - LIDAR_OFFSET[0] * np.array([np.cos(yaw), np.sin(yaw)])
            pose = token(name, "ego_pose", k)
            pose_record = {"token": pose, "timestamp": stamp, "rotation": _quaternion(yaw),
                           "translation": [float(rear[0]), float(rear[1]), 0.0]}
            self.t["ego_pose"].append(pose_record)
            for record in self.cameras(name, k, sample, stamp, pose_record):
                cams.setdefault(record["calibrated_sensor_token"], []).append(record)
            samples.append({"token": sample, "timestamp": stamp, "prev": "", "next": "",
                            "scene_token": token(name, "scene")})
            datas.append({"token": token(name, "sample_data", k), "sample_token": sample,
                          "ego_pose_token": pose, "calibrated_sensor_token": self.calib,
                          "timestamp": stamp, "fileformat": "pcd", "is_key_frame": True,
                          "height": 0, "width": 0, "prev": "", "next": "",
                          "filename": f"samples/LIDAR_TOP/{name}__{k}.pcd.bin"})
        _chain(samples)
        _chain(datas)
        self.t["sample"] += samples
        self.t["sample_data"] += datas
        for records in cams.values():  # one prev / next chain per camera
            _chain(records)
            self.t["sample_data"] += records
        return [s["token"] for s in samples]

    def agents(self, name: str, scene: Scene, steps: np.ndarray, samples: list[str]) -> int:
        states, valid = scene.agents.states[steps], scene.agents.valid[steps]  # (K, A, 7)
        count = 0
        for a, agent_id in enumerate(scene.agents.ids):
            rows = np.flatnonzero(valid[:, a])
            if not rows.size:
                continue
            kind = AgentType(int(scene.agents.types[a]))
            instance = token(name, "instance", agent_id)
            anns = [{"token": token(name, "ann", agent_id, k), "sample_token": samples[k],
                     "instance_token": instance, "attribute_tokens": [],
                     "visibility_token": "4", "prev": "", "next": "",
                     "translation": [float(states[k, a, AgentIndex.X]),
                                     float(states[k, a, AgentIndex.Y]), _HEIGHT[kind] / 2],
                     "size": [float(states[k, a, AgentIndex.WIDTH]),
                              float(states[k, a, AgentIndex.LENGTH]), _HEIGHT[kind]],
                     "rotation": _quaternion(float(states[k, a, AgentIndex.HEADING])),
                     "num_lidar_pts": 10, "num_radar_pts": 0} for k in rows]
            _chain(anns)
            self.t["sample_annotation"] += anns
            self.t["instance"].append({"token": instance, "category_token": token(
                "category", CATEGORIES[kind]), "nbr_annotations": len(anns),
                "first_annotation_token": anns[0]["token"],
                "last_annotation_token": anns[-1]["token"]})
            count += len(anns)
        return count


def _static_tables() -> dict[str, list]:
    categories = [{"token": token("category", n), "name": n, "description": n, "index": i}
                  for i, n in enumerate(CATEGORIES.values())]
    attributes = [{"token": token("attribute", n), "name": n, "description": n}
                  for n in ("vehicle.moving", "vehicle.stopped", "pedestrian.moving")]
    visibility = [{"token": "4", "level": "v80-100", "description": "visible"}]
    return {"category": categories, "attribute": attributes, "visibility": visibility}


def _scene_names(version: str, count: int) -> list[tuple[str, str]]:
    from nuscenes.utils.splits import create_splits_scenes

    lists = create_splits_scenes()
    train, val = (list(lists[k]) for k in _SPLIT_KEYS[version])
    names = []
    held = {k for k in range(count) if k % 5 == 4} or ({count - 1} if count > 1 else set())
    for k in range(count):
        pool, split = (val, "val") if (k in held and val) or not train else (train, "train")
        if not pool:
            raise ExportError(f"{count} scenes do not fit the {len(lists[_SPLIT_KEYS[version][0]])}"
                              f" + {len(lists[_SPLIT_KEYS[version][1]])} scene names of "
                              f"{version}: use --version v1.0-trainval or fewer scenes")
        names.append((pool.pop(0), split))
    return names


def _can_bus(scene: Scene, start_us: int) -> list[dict]:
    """CAN bus `pose` messages at every step of the source scene (10 Hz for SUMO worlds)."""
    ego = scene.ego.states
    heading, omega = ego[:, EgoIndex.HEADING], ego[:, EgoIndex.YAW_RATE]
    v_rear, a_rear = rear_axle_motion(ego[:, EgoIndex.VX: EgoIndex.VY + 1],
                                      ego[:, EgoIndex.AX: EgoIndex.AY + 1], heading, omega,
                                      np.array(LIDAR_OFFSET[:2]))
    rear = ego[:, :2] - LIDAR_OFFSET[0] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    return [pose_message(start_us + int(round(t * scene.dt * 1e6)), rear[t], heading[t],
                         v_rear[t], a_rear[t], omega[t]) for t in range(scene.num_steps)]


def _write(tables: dict, maps: dict[str, dict], root: Path, version: str,
           can_bus: dict[str, list], images: dict[str, bytes] | None = None) -> None:
    from PIL import Image

    (root / version).mkdir(parents=True)
    (root / "maps" / "expansion").mkdir(parents=True)
    if can_bus:
        (root / "can_bus").mkdir()
    for name, messages in can_bus.items():
        (root / "can_bus" / f"{name}_pose.json").write_text(json.dumps(messages))
    for name, records in tables.items():
        (root / version / f"{name}.json").write_text(json.dumps(records, indent=0))
    for file, data in (images or {}).items():
        (root / file).parent.mkdir(parents=True, exist_ok=True)
        (root / file).write_bytes(data)
    for location, expansion in maps.items():
        (root / "maps" / "expansion" / f"{location}.json").write_text(json.dumps(expansion))
        Image.new("L", (1, 1)).save(root / "maps" / f"{token('map', location)}.png")


def _maps_and_logs(tables: _Tables, entries, locations: dict[str, str], scenes: list[Scene]
                   ) -> dict[str, dict]:
    maps: dict[str, dict] = {}
    for entry, scene in zip(entries, scenes):
        location = locations[entry.network]
        if location not in maps:
            maps[location] = expansion_json(scene.map)
    for location in maps:
        logs = [token("log", e.scene_id) for e in entries if locations[e.network] == location]
        tables.t["map"].append({"token": token("map", location), "log_tokens": logs,
                                "category": "semantic_prior",
                                "filename": f"maps/{token('map', location)}.png"})
    return maps


def export_nuscenes(data: Path, out: Path, version: str = "v1.0-mini",
                    can_bus: bool = True, cameras: bool = True) -> ExportSummary:
    """Write `data`'s scenes under `out` (must not exist or be empty) in the nuScenes layout,
    with CAN bus `pose` messages per scene unless `can_bus` is False, and unless `cameras` is
    False one small solid JPEG per keyframe and camera of the data folder's rig
    (`cameras.json`, else the six-camera nuScenes-like rig), calibrated like nuScenes'."""
    if version not in _SPLIT_KEYS:
        raise ExportError(f"--version {version}: expected one of {', '.join(_SPLIT_KEYS)}")
    try:
        manifest = read_manifest(data)
    except ManifestError as exc:
        raise ExportError(str(exc)) from None
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):  # before any scene is read
        raise ExportError(f"--out {out}: exists and is not an empty folder")
    networks = sorted({e.network for e in manifest.scenes})
    if len(networks) > len(LOCATIONS):
        raise ExportError(f"{data}: {len(networks)} networks, the nuScenes layout has "
                          f"{len(LOCATIONS)} locations")
    locations = dict(zip(networks, LOCATIONS))
    entries = sorted(manifest.scenes, key=lambda e: e.scene_id)
    scenes = [load_scene(Path(data) / e.file) for e in entries]
    from momworld.data.cameras.rig import folder_rig

    tables = _Tables(folder_rig(data) if cameras else None)
    names = _scene_names(version, len(entries))
    keyframes = annotations = 0
    messages: dict[str, list] = {}
    for k, (entry, scene, (name, _split)) in enumerate(zip(entries, scenes, names)):
        stride = max(1, int(round(0.5 / scene.dt)))
        steps = np.arange(0, scene.num_steps, stride)
        start_us = 1_533_000_000_000_000 + k * 10**9
        samples = tables.keyframes(name, scene, steps, start_us)
        if can_bus:
            messages[name] = _can_bus(scene, start_us)
        annotations += tables.agents(name, scene, steps, samples)
        keyframes += len(steps)
        log = token("log", entry.scene_id)
        tables.t["log"].append({"token": log, "logfile": entry.scene_id, "vehicle": "momworld",
                                "date_captured": "2018-08-01",
                                "location": locations[entry.network]})
        tables.t["scene"].append({"token": token(name, "scene"), "log_token": log,
                                  "nbr_samples": len(samples), "first_sample_token": samples[0],
                                  "last_sample_token": samples[-1], "name": name,
                                  "description": f"momworld {entry.scene_id}"})
    maps = _maps_and_logs(tables, entries, locations, scenes)
    with staged_output(out, ExportError) as staging:
        _write({**tables.t, **_static_tables()}, maps, staging, version, messages,
               tables.images)
    return ExportSummary(len(entries), keyframes, annotations, out)
