"""NAVSIM's scene filters, read from its own config files, and the scenes a filter selects.

A navsim split (navtest, navtrain, navmini, navhard_two_stage, ...) is a hydra YAML file
`navsim/planning/script/config/common/train_test_split/scene_filter/<split>.yaml` holding
`num_history_frames`, `num_future_frames`, `frame_interval`, `has_route`, `max_scenes`,
`log_names` and `tokens`. `select_scenes` reproduces navsim's `filter_scenes`
(`navsim/common/dataloader.py`): a log's frames are cut into windows of
`num_history_frames + num_future_frames` frames starting every `frame_interval` frames; a
window is dropped when it is shorter, when its current frame (the last history frame) has no
route (`has_route`: empty `roadblock_ids`), or when that frame's token is not in `tokens`; the
scene is named by that token. A `frame_interval` of null (navsim's `all_scenes.yaml`,
`navmini.yaml`) means `num_history_frames + num_future_frames`: non-overlapping windows, as
navsim's `SceneFilter.__post_init__` sets it; navtest and navtrain give 1 (every frame).
momworld's own `all` is every window of every log (4 history frames = 1.5 s of past at 2 Hz
with the current one, 10 future frames = 5 s, frame interval 1, route required): it is NOT
navsim's `all_scenes` (use `--split all_scenes` with `--filters` for that).

Two-stage splits (navhard_two_stage, ...): `include_synthetic_scenes: true` adds navsim's
synthetic stage-two scenes (`synthetic`), selected by `synthetic_scene_tokens` or by the
stage-one scenes they continue; `reactive_synthetic_initial_tokens` /
`non_reactive_synthetic_initial_tokens` are kept. The pairing navsim's `run_pdm_score.py` uses
to weight them, `reactive_all_mapping` (entries `[now token, previous token, [[stage-two now
token, stage-two previous token], ...]]`: the stage-one scene at t = 0 s and at t = -0.5 s, and
their continuations at t = 4 s and 3.5 s), lives in the split's parent file
`train_test_split/<split>.yaml`, read when it is there. `max_scenes` (null in every navsim
split) is refused: navsim stops at it in the file system's listing order, which no converter
can reproduce.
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
    synthetic_tokens: tuple[str, ...] = ()  # reactive_synthetic_initial_tokens
    include_synthetic_scenes: bool = False
    synthetic_scene_tokens: frozenset[str] | None = None
    non_reactive_tokens: tuple[str, ...] = ()
    two_stage_mapping: tuple = ()  # ((now, previous, ((now2, previous2), ...)), ...)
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
        out = {"filter": self.name, "num_history_frames": self.num_history_frames,
               "num_future_frames": self.num_future_frames,
               "frame_interval": self.frame_interval, "has_route": self.has_route,
               "tokens": None if self.tokens is None else len(self.tokens)}
        if self.include_synthetic_scenes:
            out.update(include_synthetic_scenes=True, two_stage_pairs=len(self.two_stage_mapping),
                       synthetic_scene_tokens=None if self.synthetic_scene_tokens is None
                       else len(self.synthetic_scene_tokens))
        return out

    def two_stage_roles(self) -> tuple[dict[str, dict], dict[str, dict]]:
        """From the mapping: per stage-one token its role ("now" / "previous") and stage-two
        tokens, per stage-two token its stage-one token, role and pair partner."""
        one: dict[str, dict] = {}
        two: dict[str, dict] = {}
        for now, previous, pairs in self.two_stage_mapping:
            one[now] = {"role": "now", "partner": previous,
                        "stage_two_tokens": [p[0] for p in pairs]}
            one[previous] = {"role": "previous", "partner": now,
                             "stage_two_tokens": [p[1] for p in pairs if len(p) > 1]}
            for pair in pairs:
                two[pair[0]] = {"stage_one_token": now, "role": "now",
                                "partner": pair[1] if len(pair) > 1 else None}
                if len(pair) > 1:
                    two[pair[1]] = {"stage_one_token": previous, "role": "previous",
                                    "partner": pair[0]}
        return one, two


@dataclass
class WindowSelection:
    """The windows of one log: (token, first frame index) pairs."""

    windows: list[tuple[str, int]] = field(default_factory=list)


def _int(raw: dict, key: str, default: int, path: Path, minimum: int = 1) -> int:
    value = raw.get(key, default)
    value = default if value is None else value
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
    raw = _yaml(path)
    if not isinstance(raw, dict):
        raise NavsimError(f"{path}: expected a mapping of scene filter fields")
    tokens = _strings(raw, "tokens", path)
    logs = _strings(raw, "log_names", path)
    if raw.get("max_scenes") is not None:
        raise NavsimError(f"{path}: max_scenes {raw['max_scenes']!r} is not supported (navsim "
                          "stops at it in the file system's listing order); set it to null")
    history = _int(raw, "num_history_frames", 4, path)
    future = _int(raw, "num_future_frames", 10, path, minimum=0)
    synthetic = _strings(raw, "synthetic_scene_tokens", path)
    include = bool(raw.get("include_synthetic_scenes", False))
    return SceneFilter(
        name=path.stem, num_history_frames=history, num_future_frames=future,
        frame_interval=_int(raw, "frame_interval", history + future, path),
        has_route=bool(raw.get("has_route", True)),
        log_names=None if logs is None else tuple(logs),
        tokens=None if tokens is None else frozenset(tokens),
        synthetic_tokens=tuple(_strings(raw, "reactive_synthetic_initial_tokens", path) or ()),
        include_synthetic_scenes=include,
        synthetic_scene_tokens=None if synthetic is None else frozenset(synthetic),
        non_reactive_tokens=tuple(
            _strings(raw, "non_reactive_synthetic_initial_tokens", path) or ()),
        two_stage_mapping=_mapping(path) if include else (), source=str(path))


def _yaml(path: Path):
    try:
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        return yaml.load(path.read_text(), Loader=loader) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise NavsimError(f"{path}: unreadable YAML ({type(exc).__name__})") from None


def _mapping(path: Path) -> tuple:
    """`reactive_all_mapping` of the split file beside the scene_filter folder (empty when
    there is none)."""
    split = path.parent.parent / path.name if path.parent.name == "scene_filter" else None
    if split is None or not split.is_file():
        return ()
    raw = _yaml(split)
    entries = raw.get("reactive_all_mapping") if isinstance(raw, dict) else None
    if entries is None:
        return ()
    out = []
    try:
        for now, previous, pairs in entries:
            out.append((str(now), str(previous), tuple(tuple(str(t) for t in p) for p in pairs)))
    except (TypeError, ValueError):
        raise NavsimError(f"{split}: reactive_all_mapping entries must be [now token, previous "
                          "token, [[stage-two tokens], ...]]") from None
    return tuple(out)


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
