"""DriveLog files: the episode's `Scene` in the dataset's own scene format plus the loop's
arrays (and any numpy array of `extra`, e.g. the plans), in one deterministic zip
(`.drive.npz`), written atomically."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from momworld.data.scene_io import atomic_write_bytes, scene_from_bytes, scene_to_bytes
from momworld.sim.drive_log import DriveLog, Termination

__all__ = ["load_drive_log", "save_drive_log"]

_ARRAYS = ("progress", "ego_element", "planner_times", "planner_latency")
_FIXED_TIME = (2020, 1, 1, 0, 0, 0)


def _json_safe(value):
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_drive_log(log: DriveLog, path: str | Path) -> None:
    meta = {"route_id": log.route_id, "planner": log.planner, "traffic": log.traffic,
            "route_length": log.route_length, "termination": log.termination.value,
            "reason": log.reason, "wall_seconds": log.wall_seconds,
            "extra": _json_safe({k: v for k, v in log.extra.items()
                                 if not isinstance(v, np.ndarray)})}
    parts = {"scene.npz": scene_to_bytes(log.scene),
             "meta.json": json.dumps(meta, sort_keys=True).encode()}
    arrays = {name: getattr(log, name) for name in _ARRAYS}
    arrays |= {f"extra.{k}": v for k, v in log.extra.items() if isinstance(v, np.ndarray)}
    for name, value in arrays.items():
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.ascontiguousarray(value), allow_pickle=False)
        parts[f"{name}.npy"] = buf.getvalue()
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(parts):
            info = zipfile.ZipInfo(name, date_time=_FIXED_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, parts[name])
    atomic_write_bytes(path, out.getvalue())


def load_drive_log(path: str | Path) -> DriveLog:
    """Read a `.drive.npz` (ValueError naming the file when it is not one)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            meta = json.loads(zf.read("meta.json"))
            scene = scene_from_bytes(zf.read("scene.npz"), path)
            arrays = {n.removesuffix(".npy"): np.lib.format.read_array(
                io.BytesIO(zf.read(n)), allow_pickle=False)
                for n in zf.namelist() if n.endswith(".npy")}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable drive log ({exc})") from exc
    extra = meta["extra"] | {k[len("extra."):]: v for k, v in arrays.items()
                             if k.startswith("extra.")}
    return DriveLog(scene, meta["route_id"], meta["planner"], meta["traffic"],
                    float(meta["route_length"]), termination=Termination(meta["termination"]),
                    reason=meta["reason"], wall_seconds=float(meta["wall_seconds"]),
                    extra=extra, **{n: arrays[n] for n in _ARRAYS})
