"""Checks of a nuScenes download before anything is converted: every table present, every
token pointing at a record, every map location with its map files, keyframes without gaps.

Each failure is one line naming the file at fault (`NuScenesError`). The checks run on the
tables as the devkit loaded them (plain lists of dicts), so they cost no second read.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from momworld.data.errors import DataError

__all__ = ["MAX_KEYFRAME_GAP", "TABLES", "NuScenesError", "check_keyframe_gaps", "check_maps",
           "check_tables_present", "check_tokens", "load_tables"]

TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor",
          "ego_pose", "log", "scene", "sample", "sample_data", "sample_annotation", "map")

MAX_KEYFRAME_GAP = 1.0  # seconds between consecutive keyframes (2 Hz nominal, 0.5 s)

# (table, field, target table, may be empty)
_REFERENCES = (
    ("scene", "log_token", "log", False),
    ("scene", "first_sample_token", "sample", False),
    ("scene", "last_sample_token", "sample", False),
    ("sample", "scene_token", "scene", False),
    ("sample", "prev", "sample", True),
    ("sample", "next", "sample", True),
    ("sample_data", "sample_token", "sample", False),
    ("sample_data", "ego_pose_token", "ego_pose", False),
    ("sample_data", "calibrated_sensor_token", "calibrated_sensor", False),
    ("calibrated_sensor", "sensor_token", "sensor", False),
    ("sample_annotation", "sample_token", "sample", False),
    ("sample_annotation", "instance_token", "instance", False),
    ("sample_annotation", "prev", "sample_annotation", True),
    ("sample_annotation", "next", "sample_annotation", True),
    ("instance", "category_token", "category", False),
)


class NuScenesError(DataError):
    """A nuScenes folder is incomplete or inconsistent, or bad converter arguments."""


def check_tables_present(table_root: Path) -> None:
    if not table_root.is_dir():
        raise NuScenesError(f"{table_root}: no such tables folder (expected DATAROOT/VERSION "
                            "holding scene.json, sample.json, ...)")
    for name in TABLES:
        if not (table_root / f"{name}.json").is_file():
            raise NuScenesError(f"{table_root / (name + '.json')}: missing table")


def load_tables(table_root: Path) -> dict[str, list[dict]]:
    """Every table as the JSON holds it (used only to name the fault when the devkit fails)."""
    check_tables_present(table_root)
    tables = {}
    for name in TABLES:
        path = table_root / f"{name}.json"
        try:
            tables[name] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise NuScenesError(f"{path}: unreadable table ({exc})") from None
    return tables


def check_tokens(table_root: Path, tables: dict[str, list[dict]]) -> None:
    """Every reference of `_REFERENCES` and every map record's log tokens resolve."""
    tokens = {name: {r["token"] for r in tables[name]} for name in TABLES}
    for table, field, target, optional in _REFERENCES:
        known = tokens[target]
        for record in tables[table]:
            value = record.get(field, "")
            if (optional and value == "") or value in known:
                continue
            raise NuScenesError(f"{table_root / (table + '.json')}: record {record['token']} "
                                f"{field} {value!r} points to no {target} record")
    mapped = set()
    for record in tables["map"]:
        for log_token in record.get("log_tokens", []):
            if log_token not in tokens["log"]:
                raise NuScenesError(f"{table_root / 'map.json'}: record {record['token']} "
                                    f"log token {log_token!r} points to no log record")
            mapped.add(log_token)
    for record in tables["log"]:
        if record["token"] not in mapped:
            raise NuScenesError(f"{table_root / 'map.json'}: log {record['token']} "
                                f"({record.get('location', '?')}) is in no map record")


def check_maps(dataroot: Path, table_root: Path, tables: dict[str, list[dict]]) -> None:
    """Each map record's raster and each log location's map-expansion JSON exist."""
    for record in tables["map"]:
        if not (dataroot / record["filename"]).is_file():
            raise NuScenesError(f"{dataroot / record['filename']}: map file of map record "
                                f"{record['token']} (in {table_root / 'map.json'}) is missing")
    for location in sorted({log["location"] for log in tables["log"]}):
        path = dataroot / "maps" / "expansion" / f"{location}.json"
        if not path.is_file():
            raise NuScenesError(f"{path}: missing map expansion of location {location!r} "
                                f"(named in {table_root / 'log.json'})")


def check_keyframe_gaps(table_root: Path, scene: dict, timestamps_us: np.ndarray,
                        tokens: list[str]) -> None:
    """timestamps_us: (T,) keyframe times of one scene in microseconds, in order."""
    gaps = np.diff(np.asarray(timestamps_us, np.float64)) * 1e-6  # (T-1,)
    if gaps.size and (gaps.max() > MAX_KEYFRAME_GAP or gaps.min() <= 0):
        k = int(np.argmax(np.abs(gaps - 0.5)))
        raise NuScenesError(f"{table_root / 'sample.json'}: scene {scene['name']} has a "
                            f"{gaps[k]:.2f} s step between keyframes {tokens[k]} and "
                            f"{tokens[k + 1]} (2 Hz keyframes, at most {MAX_KEYFRAME_GAP} s)")
