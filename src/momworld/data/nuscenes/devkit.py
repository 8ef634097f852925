"""Loading a nuScenes folder with nuscenes-devkit, every fault reported as one line.

The devkit pins numpy < 2 and shapely ~= 2.0 in its metadata but runs with current ones:
install it with `pip install --no-deps nuscenes-devkit` plus the `nuscenes` extra (see README).
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

from momworld.data.nuscenes.map_reader import index_map
from momworld.data.nuscenes.tables import (TABLES, NuScenesError, check_keyframe_gaps,
                                           check_maps, check_tables_present, check_tokens,
                                           load_tables)

__all__ = ["load_devkit", "official_splits"]

_SPLIT_NAMES = {"v1.0-mini": {"mini_train": "train", "mini_val": "val"},
                "v1.0-trainval": {"train": "train", "val": "val"}}


def _import_devkit():
    try:
        from nuscenes.map_expansion.map_api import NuScenesMap
        from nuscenes.nuscenes import NuScenes
    except ImportError as exc:
        raise NuScenesError(f"nuscenes-devkit is not installed ({exc}): `pip install --no-deps "
                            "nuscenes-devkit` and `pip install momworld[nuscenes]`") from None
    return NuScenes, NuScenesMap


def _quiet(call, *args, **kwargs):
    with contextlib.redirect_stdout(io.StringIO()):
        return call(*args, **kwargs)


def _load_tables(dataroot: Path, version: str):
    NuScenes, _ = _import_devkit()
    table_root = dataroot / version
    check_tables_present(table_root)
    try:
        nusc = _quiet(NuScenes, version=version, dataroot=str(dataroot), verbose=False)
    except Exception as exc:  # the devkit asserts or fails on a lookup: find the fault
        tables = load_tables(table_root)
        check_tokens(table_root, tables)
        check_maps(dataroot, table_root, tables)
        raise NuScenesError(f"{table_root}: nuscenes-devkit cannot load the tables "
                            f"({type(exc).__name__}: {exc})") from None
    tables = {name: getattr(nusc, name) for name in TABLES}
    check_tokens(table_root, tables)
    check_maps(dataroot, table_root, tables)
    return nusc


def _check_keyframes(nusc, table_root: Path) -> None:
    """Every keyframe has its LIDAR_TOP sample_data (the ego pose), no gap in time."""
    from momworld.data.nuscenes.tracks import keyframe_tokens

    for scene in nusc.scene:
        tokens = keyframe_tokens(nusc, scene)
        samples = [nusc.get("sample", t) for t in tokens]
        for sample in samples:
            if "LIDAR_TOP" not in sample["data"]:
                raise NuScenesError(f"{table_root / 'sample_data.json'}: keyframe "
                                    f"{sample['token']} of {scene['name']} has no LIDAR_TOP "
                                    "sample_data (its ego pose)")
        stamps = np.array([s["timestamp"] for s in samples], np.int64)
        check_keyframe_gaps(table_root, scene, stamps, tokens)


def load_devkit(dataroot: Path, version: str) -> tuple[object, dict[str, object]]:
    """(NuScenes, {location: NuScenesMap}) of a checked download; raises `NuScenesError`."""
    _, NuScenesMap = _import_devkit()
    nusc = _load_tables(dataroot, version)
    _check_keyframes(nusc, dataroot / version)
    maps = {}
    for location in sorted({log["location"] for log in nusc.log}):
        path = dataroot / "maps" / "expansion" / f"{location}.json"
        try:
            maps[location] = _quiet(NuScenesMap, dataroot=str(dataroot), map_name=location)
            index_map(maps[location])  # before the workers fork: they share it
        except Exception as exc:
            raise NuScenesError(f"{path}: nuscenes-devkit cannot read this map expansion "
                                f"({type(exc).__name__}: {exc})") from None
    return nusc, maps


def official_splits(nusc, version: str) -> dict[str, str]:
    """{scene name: "train" | "val"} from `nuscenes.utils.splits`; a scene of the tables that
    the version's official splits do not hold is an error (it names scene.json)."""
    from nuscenes.utils.splits import create_splits_scenes

    lists = _quiet(create_splits_scenes, verbose=False)
    wanted = {name: split for key, split in _SPLIT_NAMES[version].items()
              for name in lists[key]}
    out = {}
    for scene in nusc.scene:
        if scene["name"] not in wanted:
            raise NuScenesError(f"{Path(nusc.dataroot) / version / 'scene.json'}: scene "
                                f"{scene['name']} is in no official {version} split "
                                f"({', '.join(_SPLIT_NAMES[version])})")
        out[scene["name"]] = wanted[scene["name"]]
    return out
