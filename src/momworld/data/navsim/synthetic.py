"""navhard's stage-two scenes: navsim's pickled synthetic scenes, read without navsim.

Layout (navsim `Scene.save_to_disk` / `Scene.load_from_disk`, `navsim/common/dataclasses.py`):
`synthetic_scene_pickles/<scene_token>.pkl` holds a dict
- `scene_metadata`: `log_name`, `scene_token`, `map_name`, `initial_token` (the current
  frame's token: the scene's name in navsim), `num_history_frames`, `num_future_frames`,
  `corresponding_original_scene` (the FINAL frame token of the stage-one scene it continues)
  and `corresponding_original_initial_token`;
- `frames`: dicts with `token`, `timestamp` (microseconds), `roadblock_ids`, `traffic_lights`,
  `annotations` (navsim `Annotations` as a dict: `boxes`, `names`, `velocity_3d`,
  `instance_tokens`, `track_tokens`, in the same rear-axle frame as the OpenScene logs: navsim
  turns both into tracked objects by the same `annotations_to_detection_tracks`),
  `ego_status` (`ego_pose` x, y, heading of the rear axle in the map frame when
  `in_global_frame`, `ego_velocity`, `ego_acceleration` in the ego frame, `driving_command`),
  `lidar_path`, `camera_dict` (lower-case camera names, the OpenScene `cams` fields);
- `extended_traffic_light_data`, `extended_detections_tracks`: per 0.5 s step after the last
  frame, nuPlan `TrafficLightStatuses` and `DetectionsTracks` objects (map-frame boxes), or None.

`read_synthetic` turns the frames into OpenScene-style frame dicts (so `scene.build_scene`
converts them like log frames) and the extended steps into plain arrays; `select_synthetic`
reproduces navsim's `filter_synthetic_scenes` (`navsim/common/dataloader.py`).

What cannot be known here without the real navhard files: the nuPlan objects are read by
their attribute names in nuplan-devkit (`DetectionsTracks.tracked_objects.tracked_objects`,
`Agent._box` (`OrientedBox._center` StateSE2, `_length`, `_width`), `_velocity` (StateVector2D
`_x`, `_y`), `_metadata.track_token`, `_tracked_object_type` (its enum value),
`TrafficLightStatuses.traffic_lights[*].lane_connector_id` / `status`); an object that lacks
them is an error naming the file, never a silent zero. Whether the real pickles hold future
frames (`num_future_frames` > 0) or only the extended steps is read from each file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from momworld.data.navsim.foreign_pickle import Foreign, field as get, load_foreign
from momworld.data.navsim.logs import NavsimError

__all__ = ["META_KEYS", "ExtendedFuture", "SyntheticScene", "index_synthetic", "read_synthetic",
           "select_synthetic"]

META_KEYS = ("log_name", "scene_token", "map_name", "initial_token", "num_history_frames",
             "num_future_frames", "corresponding_original_scene")
_TYPES = {0: "vehicle", 1: "pedestrian", 2: "bicycle"}  # nuPlan TrackedObjectType values
_RED = 2  # nuPlan TrafficLightStatusType.RED


@dataclass
class ExtendedFuture:
    """The steps after a synthetic scene's last frame (0.5 s apart): per step the agents as
    (N, 7) rows x, y, heading, vx, vy, length, width in the map frame, their track tokens and
    type names, and the lane connector ids whose light is red."""

    agents: list[np.ndarray] = field(default_factory=list)
    tracks: list[list[str]] = field(default_factory=list)
    names: list[list[str]] = field(default_factory=list)
    red: list[list[str]] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"dt": 0.5, "agents": [np.round(a, 4).tolist() for a in self.agents],
                "track_tokens": self.tracks, "names": self.names, "red_connectors": self.red,
                "frame": "map", "columns": ["x", "y", "heading", "vx", "vy", "length", "width"]}


@dataclass
class SyntheticScene:
    path: Path
    metadata: dict
    frames: list[dict]  # OpenScene-style frame dicts
    extended: ExtendedFuture

    @property
    def token(self) -> str:
        return str(self.metadata["initial_token"])


def _load(path: Path) -> dict:
    try:
        data = load_foreign(Path(path).read_bytes())
    except OSError:
        raise NavsimError(f"{path}: no such synthetic scene file") from None
    except Exception as exc:  # truncated or foreign bytes: any unpickling error
        raise NavsimError(f"{path}: not a readable synthetic scene pickle "
                          f"({type(exc).__name__})") from None
    if not isinstance(data, dict) or "scene_metadata" not in data or "frames" not in data:
        raise NavsimError(f"{path}: expected a navsim scene dict with scene_metadata and frames")
    meta = data["scene_metadata"]
    missing = [k for k in META_KEYS if not isinstance(meta, dict) or k not in meta]
    if missing:
        raise NavsimError(f"{path}: scene_metadata has no {', '.join(missing)}")
    return data


def _quaternion(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _frame(path: Path, k: int, raw: dict, meta: dict, lidar2ego: dict) -> dict:
    """One synthetic frame as an OpenScene frame dict."""
    try:
        ego, anns = raw["ego_status"], raw["annotations"]
        if not bool(get(ego, "in_global_frame", default=True)):
            raise NavsimError(f"{path}: frame {k} ego_status is not in the global frame")
        pose = np.asarray(get(ego, "ego_pose"), np.float64).reshape(3)
        velocity = np.asarray(get(ego, "ego_velocity"), np.float64).reshape(-1)[:2]
        accel = np.asarray(get(ego, "ego_acceleration"), np.float64).reshape(-1)[:2]
        frame = {"token": str(raw["token"]), "timestamp": int(raw["timestamp"]),
                 "log_name": str(meta["log_name"]), "map_location": str(meta["map_name"]),
                 "roadblock_ids": list(raw["roadblock_ids"]),
                 "traffic_lights": [(str(c), bool(r)) for c, r in raw["traffic_lights"]],
                 "ego2global_translation": np.array([pose[0], pose[1], 0.0]),
                 "ego2global_rotation": _quaternion(float(pose[2])),
                 "ego_dynamic_state": [*velocity, *accel],
                 "driving_command": np.asarray(get(ego, "driving_command")),
                 "anns": {"gt_boxes": np.asarray(get(anns, "boxes"), np.float64).reshape(-1, 7),
                          "gt_names": list(get(anns, "names")),
                          "gt_velocity_3d": np.asarray(get(anns, "velocity_3d"),
                                                       np.float64).reshape(-1, 3),
                          "track_tokens": list(get(anns, "track_tokens")),
                          "instance_tokens": list(get(anns, "instance_tokens", default=[]))},
                 "cams": {str(n).upper(): c for n, c in (raw.get("camera_dict") or {}).items()
                          if c},
                 **lidar2ego}
    except NavsimError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise NavsimError(f"{path}: frame {k} is missing or has a bad field ({exc})") from None
    if frame["anns"]["gt_boxes"].shape[0] != len(frame["anns"]["track_tokens"]):
        raise NavsimError(f"{path}: frame {k} annotations differ in length")
    return frame


def _need(path: Path, obj, *names):
    value = get(obj, *names)
    if value is None:
        raise NavsimError(f"{path}: extended future object {obj!r} has no {names[0]}")
    return value


def _extended(path: Path, data: dict) -> ExtendedFuture:
    out = ExtendedFuture()
    for step in data.get("extended_detections_tracks") or []:
        objects = _need(path, _need(path, step, "tracked_objects"), "tracked_objects")
        rows, tracks, names = [], [], []
        for obj in objects:
            box = _need(path, obj, "_box", "box")
            centre = _need(path, box, "_center", "center")
            velocity = get(obj, "_velocity", "velocity")
            kind = get(obj, "_tracked_object_type", "tracked_object_type")
            value = kind.args[0] if isinstance(kind, Foreign) and kind.args else kind
            value = value[0] if isinstance(value, tuple) else value
            vx, vy = (0.0, 0.0) if velocity is None else (
                float(_need(path, velocity, "_x", "x")), float(_need(path, velocity, "_y", "y")))
            rows.append([float(_need(path, centre, "x")), float(_need(path, centre, "y")),
                         float(_need(path, centre, "heading")), vx, vy,
                         float(_need(path, box, "_length", "length")),
                         float(_need(path, box, "_width", "width"))])
            tracks.append(str(get(_need(path, obj, "_metadata", "metadata"), "track_token")))
            names.append(_TYPES.get(int(value) if value is not None else -1, "generic_object"))
        out.agents.append(np.asarray(rows, np.float64).reshape(-1, 7))
        out.tracks.append(tracks)
        out.names.append(names)
    for step in data.get("extended_traffic_light_data") or []:
        red = []
        for light in _need(path, step, "traffic_lights"):
            status = get(light, "status")
            value = status.args[0] if isinstance(status, Foreign) and status.args else status
            if int(value) == _RED:
                red.append(str(_need(path, light, "lane_connector_id")))
        out.red.append(red)
    return out


def read_synthetic(path: Path, lidar2ego: dict | None = None) -> SyntheticScene:
    """One synthetic scene file, checked; `lidar2ego` (the log frames' lidar mount) is copied
    into each frame so camera extrinsics can be put in the ego frame."""
    path = Path(path)
    data = _load(path)
    meta = dict(data["scene_metadata"])
    frames = [_frame(path, k, raw, meta, lidar2ego or {}) for k, raw in
              enumerate(data["frames"])]
    history = int(meta["num_history_frames"])
    if not frames or not 1 <= history <= len(frames):
        raise NavsimError(f"{path}: {len(frames)} frames for {history} history frames")
    return SyntheticScene(path, meta, frames, _extended(path, data))


def index_synthetic(folder: Path) -> dict[str, list[tuple[Path, dict]]]:
    """(file, scene_metadata) of every synthetic scene in `folder`, by log name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise NavsimError(f"--synthetic-scenes {folder}: no such folder")
    by_log: dict[str, list[tuple[Path, dict]]] = {}
    for path in sorted(folder.glob("*.pkl")):
        meta = dict(_load(path)["scene_metadata"])
        by_log.setdefault(str(meta["log_name"]), []).append((path, meta))
    return by_log


def select_synthetic(entries: list[tuple[Path, dict]], scene_filter, final_tokens: set[str]
                     ) -> list[tuple[Path, dict]]:
    """navsim's `filter_synthetic_scenes` on one log's synthetic scenes: with
    `synthetic_scene_tokens` the listed ones; else those continuing a selected stage-one scene
    (`corresponding_original_scene` among its final-frame tokens)."""
    wanted = scene_filter.synthetic_scene_tokens
    out = []
    for path, meta in entries:
        if wanted is not None:
            if str(meta["initial_token"]) in wanted:
                out.append((path, meta))
        elif str(meta["corresponding_original_scene"]) in final_tokens:
            out.append((path, meta))
    return out
