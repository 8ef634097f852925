"""NAVSIM's scene filters, read from its own config files, and the scenes a filter selects.

A navsim split (navtest, navtrain, navmini, navhard_two_stage, ...) is a hydra YAML file
`navsim/planning/script/config/common/train_test_split/scene_filter/<split>.yaml` holding
`num_history_frames`, `num_future_frames`, `frame_interval`, `has_route`, `max_scenes`,
`log_names` and `tokens`. `select_scenes` reproduces navsim's `filter_scenes`
(`navsim/common/dataloader.py`): a log's frames are cut into windows of
`num_history_frames + num_future_frames` frames starting every `frame_interval` frames; a
window is dropped when it is shorter, when its current frame (the last history frame) has no
route (`has_route`: empty `roadblock_ids`), or when that frame's token is not in `tokens`; the
scene is named by that token. `all` is navsim's `all_scenes` filter (4 history frames = 1.5 s of
past at 2 Hz plus the current one, 10 future frames = 5 s, every frame, route required).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from momworld.data.navsim.logs import NavsimError

__all__ = ["FILTER_FOLDER", "SceneFilter", "WindowSelection", "load_filter", "select_scenes"]

FILTER_FOLDER = "navsim/planning/script/config/common/train_test_split/scene_filter"


@dataclass(frozen=True)
class SceneFilter:
    name: str = "all"
    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: int = 1
    has_route: bool = True
    max_scenes: int | None = None
    log_names: tuple[str, ...] | None = None
    tokens: frozenset[str] | None = None
    synthetic_tokens: tuple[str, ...] = ()  # navhard's stage-two start tokens
    source: str = ""

    @property
    def dataset_split(self) -> str:
        """The manifest's split of these scenes: "train" for navsim's training filters
        (navtrain, ...), "val" for the evaluation ones (navtest, navhard, ...), "" for `all`
        (momworld then splits by map location)."""
        if self.name == "all":
            return ""
        return "train" if "train" in self.name else "val"

    @property
    def num_frames(self) -> int:
        return self.num_history_frames + self.num_future_frames

    def arguments(self) -> dict:
        return {"filter": self.name, "num_history_frames": self.num_history_frames,
                "num_future_frames": self.num_future_frames,
                "frame_interval": self.frame_interval, "has_route": self.has_route,
                "tokens": None if self.tokens is None else len(self.tokens)}


@dataclass
class WindowSelection:
    """The windows of one log: (token, first frame index) pairs."""

    windows: list[tuple[str, int]] = field(default_factory=list)


def _int(raw: dict, key: str, default: int, path: Path, minimum: int = 1) -> int:
    value = raw.get(key, default)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise NavsimError(f"{path}: {key} must be a whole number >= {minimum}, got {value!r}")
    return value


def _strings(raw: dict, key: str, path: Path) -> list[str] | None:
    value = raw.get(key)
    if value is None:
        return None
    if not isinstance(value, list):
        raise NavsimError(f"{path}: {key} must be a list")
    return [str(v) for v in value]


def load_filter(split: str, filters: Path | None = None) -> SceneFilter:
    """`split` is `all`, a YAML file, or a split name looked up in `filters` (a navsim checkout
    or its scene_filter folder)."""
    if split == "all":
        return SceneFilter()
    path = Path(split)
    if not path.suffix:
        if filters is None:
            raise NavsimError(f"--split {split}: give --filters (a navsim checkout or its "
                              f"{FILTER_FOLDER} folder) or the YAML file itself")
        folder = Path(filters)
        folder = folder / FILTER_FOLDER if (folder / FILTER_FOLDER).is_dir() else folder
        path = folder / f"{split}.yaml"
    if not path.is_file():
        raise NavsimError(f"{path}: no such scene filter file")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise NavsimError(f"{path}: unreadable YAML ({type(exc).__name__})") from None
    if not isinstance(raw, dict):
        raise NavsimError(f"{path}: expected a mapping of scene filter fields")
    tokens = _strings(raw, "tokens", path)
    logs = _strings(raw, "log_names", path)
    max_scenes = raw.get("max_scenes")
    return SceneFilter(
        name=path.stem, num_history_frames=_int(raw, "num_history_frames", 4, path),
        num_future_frames=_int(raw, "num_future_frames", 10, path, minimum=0),
        frame_interval=_int(raw, "frame_interval", 1, path),
        has_route=bool(raw.get("has_route", True)),
        max_scenes=None if max_scenes is None else int(max_scenes),
        log_names=None if logs is None else tuple(logs),
        tokens=None if tokens is None else frozenset(tokens),
        synthetic_tokens=tuple(_strings(raw, "reactive_synthetic_initial_tokens", path) or ()),
        source=str(path))


def select_scenes(frames: list[dict], scene_filter: SceneFilter) -> WindowSelection:
    """navsim's windows of one log (see the module docstring), in log order."""
    size, current = scene_filter.num_frames, scene_filter.num_history_frames - 1
    selection = WindowSelection()
    for start in range(0, len(frames), scene_filter.frame_interval):
        if start + size > len(frames):
            continue
        frame = frames[start + current]
        if scene_filter.has_route and len(frame["roadblock_ids"]) == 0:
            continue
        token = str(frame["token"])
        if scene_filter.tokens is not None and token not in scene_filter.tokens:
            continue
        selection.windows.append((token, start))
    return selection
