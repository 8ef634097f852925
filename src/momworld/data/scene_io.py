"""Scene files on disk: one compressed, byte-deterministic `.npz` per scene.

Arrays are packed flat (polylines concatenated with offsets); ids, names and metadata go in
one JSON string. The zip entries carry a fixed timestamp, so the same scene always gives the
same bytes. Files are written to a temporary name in the same folder and renamed.
"""

from __future__ import annotations

import io
import json
import os
import re
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

from momworld.data.errors import REPAIR_HINT, DatasetError
from momworld.data.schema import (
    AgentTracks,
    EgoTrack,
    Junction,
    Lane,
    LaneConnector,
    MapData,
    Scene,
    SceneMetadata,
    TurnDirection,
)

__all__ = ["FORMAT_VERSION", "SceneFileError", "atomic_write_bytes", "load_scene",
           "orphaned_temporaries", "remove_orphaned_temporaries", "save_scene",
           "scene_from_bytes", "scene_to_bytes"]

FORMAT_VERSION = 1
_FIXED_TIME = (1980, 1, 1, 0, 0, 0)


class SceneFileError(DatasetError):
    """A scene file is missing, truncated, corrupt, changed or of another format version."""


def _pack(polylines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(polylines) + 1, np.int64)
    offsets[1:] = np.cumsum([len(p) for p in polylines]) if polylines else []
    points = np.concatenate(polylines).astype(np.float64) if polylines else np.zeros((0, 2))
    return points, offsets


def _unpack(points: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    return [points[offsets[i]: offsets[i + 1]] for i in range(len(offsets) - 1)]


def _lane_arrays(prefix: str, lanes: list[Lane]) -> dict[str, np.ndarray]:
    out = {}
    for part in ("centerline", "left_boundary", "right_boundary"):
        pts, off = _pack([getattr(x, part) for x in lanes])
        out[f"{prefix}_{part}"] = pts
        out[f"{prefix}_{part}_offsets"] = off
    out[f"{prefix}_width"] = np.array([x.width for x in lanes], np.float64)
    out[f"{prefix}_speed_limit"] = np.array([x.speed_limit for x in lanes], np.float64)
    return out


def scene_to_bytes(scene: Scene) -> bytes:
    """Serialise a scene to deterministic compressed npz bytes."""
    m = scene.map
    arrays: dict[str, np.ndarray] = {
        "ego_states": scene.ego.states.astype(np.float64),
        "agent_states": scene.agents.states.astype(np.float64),
        "agent_valid": scene.agents.valid.astype(bool),
        "agent_types": scene.agents.types.astype(np.int64),
        "light_states": scene.light_states.astype(np.int64),
        "commands": scene.commands.astype(np.int64),
        **_lane_arrays("lane", m.lanes),
        **_lane_arrays("conn", m.connectors),
        "conn_turn": np.array([int(c.turn) for c in m.connectors], np.int64),
    }
    jpts, joff = _pack([j.polygon for j in m.junctions])
    arrays["junction_polygon"], arrays["junction_polygon_offsets"] = jpts, joff
    meta = {
        "format_version": FORMAT_VERSION,
        "metadata": {
            "scene_id": scene.metadata.scene_id, "network": scene.metadata.network,
            "seed": scene.metadata.seed, "dt": scene.metadata.dt,
            "source": scene.metadata.source, "extra": scene.metadata.extra,
        },
        "ego_size": [scene.ego.length, scene.ego.width],
        "agent_ids": scene.agents.ids,
        "lane_ids": [x.id for x in m.lanes],
        "lane_edges": [x.edge_id for x in m.lanes],
        "conn_ids": [c.id for c in m.connectors],
        "conn_edges": [c.edge_id for c in m.connectors],
        "conn_incoming": [c.incoming for c in m.connectors],
        "conn_outgoing": [c.outgoing for c in m.connectors],
        "conn_junction": [c.junction_id for c in m.connectors],
        "junction_ids": [j.id for j in m.junctions],
        "map_name": m.name,
        "route": scene.route,
    }
    arrays["meta_json"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), np.uint8)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_FIXED_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            arr_buf = io.BytesIO()
            np.lib.format.write_array(arr_buf, np.ascontiguousarray(arrays[key]),
                                      allow_pickle=False)
            zf.writestr(info, arr_buf.getvalue())
    return buf.getvalue()


# the temporary name `atomic_write_bytes` gives `NAME`: `.NAME.` + tempfile's 8 random
# characters + `.tmp`, in NAME's folder
_TEMP_RANDOM = re.compile(r"[a-z0-9_]{8}")


def orphaned_temporaries(path: str | Path) -> list[Path]:
    """The temporary files of `atomic_write_bytes(path, ...)` in `path`'s folder: what a
    writer of `path` killed before its rename leaves behind (nothing of another file)."""
    path = Path(path)
    prefix = f".{path.name}."
    try:
        names = os.listdir(path.parent)
    except FileNotFoundError:
        return []
    return sorted(path.parent / n for n in names
                  if n.startswith(prefix) and n.endswith(".tmp")
                  and _TEMP_RANDOM.fullmatch(n[len(prefix):-4]))


def remove_orphaned_temporaries(*paths: str | Path) -> int:
    """Remove the temporaries killed writers of `paths` left; returns how many. Call it only
    where this process is the one writer of those paths (a stage's chunk, before writing its
    own files; a shard's own manifest): a live writer of the same path would lose its file."""
    removed = 0
    for path in paths:
        for tmp in orphaned_temporaries(path):
            try:
                tmp.unlink()
                removed += 1
            except FileNotFoundError:  # removed meanwhile (a retry of the same chunk)
                pass
    return removed


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_scene(scene: Scene, path: str | Path) -> bytes:
    """Write a scene atomically; returns the bytes written (for hashing)."""
    data = scene_to_bytes(scene)
    atomic_write_bytes(path, data)
    return data


def _lanes(z, prefix: str, ids, edges, cls=Lane, extra=None) -> list:
    parts = {p: _unpack(z[f"{prefix}_{p}"], z[f"{prefix}_{p}_offsets"])
             for p in ("centerline", "left_boundary", "right_boundary")}
    out = []
    for i, lane_id in enumerate(ids):
        kwargs = dict(id=lane_id, centerline=parts["centerline"][i],
                      left_boundary=parts["left_boundary"][i],
                      right_boundary=parts["right_boundary"][i],
                      width=float(z[f"{prefix}_width"][i]),
                      speed_limit=float(z[f"{prefix}_speed_limit"][i]), edge_id=edges[i])
        if extra is not None:
            kwargs.update(extra(i))
        out.append(cls(**kwargs))
    return out


def load_scene(path: str | Path) -> Scene:
    """Read a scene written by `save_scene`; raises `SceneFileError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise SceneFileError(f"{path}: no such scene file; {REPAIR_HINT}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SceneFileError(f"{path}: cannot be read ({exc})") from exc
    return scene_from_bytes(data, path)


def scene_from_bytes(data: bytes, name: str | Path = "scene") -> Scene:
    """Parse the bytes of a scene file; `name` (its path) is named in a `SceneFileError`."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            z = {key: npz[key] for key in npz.files}  # read each entry once, not per lane
        meta = json.loads(bytes(z["meta_json"]).decode())
        version = meta.get("format_version")
        if version != FORMAT_VERSION:
            raise SceneFileError(f"{name}: format version {version}, this momworld reads "
                                 f"version {FORMAT_VERSION}")
        return _scene(z, meta)
    except SceneFileError:
        raise
    except (OSError, KeyError, ValueError, TypeError, IndexError, EOFError, zipfile.BadZipFile,
            zlib.error) as exc:
        raise SceneFileError(f"{name}: truncated or corrupt scene file "
                             f"({type(exc).__name__}: {exc}); {REPAIR_HINT}") from exc


def _scene(z: dict[str, np.ndarray], meta: dict) -> Scene:
    lanes = _lanes(z, "lane", meta["lane_ids"], meta["lane_edges"])
    connectors = _lanes(
        z, "conn", meta["conn_ids"], meta["conn_edges"], LaneConnector,
        lambda i: dict(incoming=meta["conn_incoming"][i], outgoing=meta["conn_outgoing"][i],
                       turn=TurnDirection(int(z["conn_turn"][i])),
                       junction_id=meta["conn_junction"][i]))
    polys = _unpack(z["junction_polygon"], z["junction_polygon_offsets"])
    junctions = [Junction(j, p) for j, p in zip(meta["junction_ids"], polys)]
    md = meta["metadata"]
    return Scene(
        metadata=SceneMetadata(md["scene_id"], md["network"], int(md["seed"]), float(md["dt"]),
                               md["source"], md["extra"]),
        ego=EgoTrack(z["ego_states"], *meta["ego_size"]),
        agents=AgentTracks(z["agent_states"], z["agent_valid"], z["agent_types"],
                           meta["agent_ids"]),
        map=MapData(lanes, connectors, junctions, meta["map_name"]),
        light_states=z["light_states"],
        route=meta["route"],
        commands=z["commands"],
    )
