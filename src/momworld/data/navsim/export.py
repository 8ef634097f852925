"""A momworld data folder written in the OpenScene / nuPlan layout (for tests and benchmarks).

    OUT/navsim_logs/<split>/<scene id>.pkl    one OpenScene log per scene, 2 Hz frames
    OUT/maps/<location>/momworld/map.gpkg     one nuPlan-style map per network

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

from momworld.data.conversion import staged_output
from momworld.data.manifest import ManifestError, read_manifest
from momworld.data.navsim.gpkg_write import MapIds, write_nuplan_map
from momworld.data.navsim.logs import LOG_DT, NavsimError
from momworld.data.navsim.scene import CENTRE_OFFSET
from momworld.data.sampling import STEP_TIMES_KEY
from momworld.data.scene_io import load_scene
from momworld.data.schema import AgentType, EgoIndex, LightState, Scene

__all__ = ["LOCATIONS", "ExportSummary", "export_navsim", "scene_frames"]

LOCATIONS = ("us-ma-boston", "us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood",
             "sg-one-north")
TYPE_NAMES = {AgentType.VEHICLE: "vehicle", AgentType.PEDESTRIAN: "pedestrian",
              AgentType.BICYCLE: "bicycle", AgentType.STATIC: "generic_object"}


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
            "lidar2ego_translation": np.array([1.5, 0.0, 1.8]),
            "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]), "cams": {}, "lidar_path": ""})
    for a, b in zip(frames, frames[1:]):
        a["sample_next"], b["sample_prev"] = b["token"], a["token"]
    return frames


def export_navsim(data: Path, out: Path, split: str = "trainval") -> ExportSummary:
    """Write `data`'s scenes under `out` (must not exist or be empty) in the OpenScene layout."""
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
        frames = _write_all(Path(data), manifest, locations, staging, split)
    return ExportSummary(len(manifest.scenes), frames, len(networks), out)


def _write_all(data: Path, manifest, locations: dict, root: Path, split: str) -> int:
    ids: dict[str, MapIds] = {}
    logs = root / "navsim_logs" / split
    logs.mkdir(parents=True)
    count = 0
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
        count += len(frames)
    return count
