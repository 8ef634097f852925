"""The one nested configuration: `MomWorldConfig(data, model, train)`, presets, overrides.

Presets are small named override sets applied to the defaults; ablations are override sets too
(`ablation_rows()`), never config copies. Overrides are dotted `key=value` strings:
`apply_overrides(cfg, ["model.scorer.num_candidates=2048", "model.world.smd=false"])`.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from momworld.data.config import DataConfig
from momworld.model.config import ModelConfig
from momworld.training.config import TrainConfig

__all__ = [
    "AblationRow",
    "ConfigError",
    "MomWorldConfig",
    "PRESETS",
    "ablation_rows",
    "apply_overrides",
    "config_diff",
    "preset_config",
]


class ConfigError(ValueError):
    """A bad config key, value or preset name."""


@dataclass(frozen=True)
class MomWorldConfig:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, Any]:
        return _to_plain(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MomWorldConfig:
        return _from_plain(cls, data, "")

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> MomWorldConfig:
        return cls.from_dict(json.loads(text))

    def save(self, path: str | Path) -> None:
        from momworld.data.scene_io import atomic_write_bytes

        atomic_write_bytes(path, self.to_json().encode())

    @classmethod
    def load(cls, path: str | Path) -> MomWorldConfig:
        try:
            return cls.from_json(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read config JSON ({exc})") from exc


PRESETS: dict[str, tuple[str, ...]] = {
    # paper Table app_config
    "navsim": (
        "data.num_waypoints=40", "data.waypoint_interval=0.1", "data.rollout_steps=40",
        "data.rollout_interval=0.1", "data.max_agents=30", "model.scorer.num_candidates=16384",
    ),
    "nuscenes-6s": ("data.num_waypoints=12", "data.rollout_steps=12",
                    "model.scorer.num_candidates=8192"),
    "nuscenes-3s": ("data.num_waypoints=6", "data.rollout_steps=6",
                    "model.scorer.num_candidates=8192"),
    # the built-in SUMO world: sized for CPU training; evaluated open loop (L2-ranked), so the
    # candidate score leans on imitation (weight 4.0 on log pi_imi instead of NAVSIM's 0.03:
    # the PDM sub-score terms pull the plan towards standing still on unseen networks; on a
    # selection split of training networks, weight 4 vs 1 was -0.08 m L2 Avg [-0.13, -0.04]
    # over 3 base-planner seeds on 6 networks and -0.22 m [-0.36, -0.09] on 27 networks).
    # MoFlow recipe for runs of a few hundred steps: Adam moves the HARF gate logit b by ~lr
    # per step, so at the paper's b = -4 and lr 2e-4 sigma(b) cannot leave 0.018; here b
    # starts at 0 (sigma 0.5) and learns 50x faster. The vector field's output layer starts at
    # zero (the flow begins as the identity) at the base lr: a randomly initialised field at
    # 5x lr still moved tau_hat 12.4 m from tau0 after 500 demo steps (L2 at 1 s 11.8 vs
    # 1.84 m; its validation L_fm 0.180, the zero field's 0.178: nothing learned), so HARF
    # shut the gate (sigma(b) 0.057); zero-initialised: tau_hat within 2.1 m, sigma(b) 0.31,
    # the refined plan 0.26 m from tau0 (seed 0, the demo's world and budget).
    # L_world kept off the scene encoder: the vector encoder has no L_percep to anchor Q_t, and
    # with the joint objective the +SMD row's scene queries collapsed (across-scene std of Q_t
    # 0.10 vs the base planner's 0.36, L_future 0.002; L2 Avg 8.78 / 11.86 m over seeds 0 / 1 at
    # 250 steps on a selection split of the training networks); kept off: std 0.54, 5.97 / 5.92
    # Closed loop (README, Closed-loop driving): route features and candidate geometry made
    # the base planner drive 3x farther on the 48 held-out routes (DS 24.4 vs 9.2, 3 seeds);
    # the gates of S_i (log p of TLC, NC, DAC, DDC) weighted 3 each instead of 0.1-0.9, chosen
    # on the validation networks (DS +7.2 [+2.1, +13.4] over 3 seeds; 1, 10 and 30 scored lower;
    # held out: DS 35.0 vs 24.4, +10.6 [+5.9, +15.4], 3 seeds paired over the 48 routes);
    # the red-connector test at the ego box's front as well (`red_at_front`): with one round
    # of aggregation, validation DS +5.0 [-2.3, +13.2] and red lights run 4.7 vs 8.3 a seed;
    # held out red lights 6.0 vs 10.3 a seed and off-road endings 6.7 vs 11.7 (3 seeds); on
    # expert frames alone no change (validation DS +2.0 [-3.9, +7.7]); route-following
    # candidates scored beside the vocabulary (`route_candidates`, inference only; lateral
    # acceleration cap 2 m/s^2 chosen on the validation networks over 1.5 and 3): with two
    # rounds of aggregation, validation DS +12.1 [+2.1, +22.1], held out DS 59.4 vs 46.3,
    # +13.1 [+7.7, +18.5] (3 seeds paired over the 48 routes), blocked endings 1.0 vs 7.7 a seed
    "sumo-6s": ("data.num_waypoints=12", "data.rollout_steps=12", "data.max_polylines=48",
                "data.points_per_polyline=10", "model.scorer.imitation_weight=4.0",
                "model.dim=128", "model.ffn=512", "model.heads=4",
                "model.scorer.num_candidates=1024", "model.refine.gate_init=0",
                "model.refine.gate_lr_scale=50", "model.flow.zero_init_output=true",
                "model.world.encoder_gradient=false", "model.encoder.route_features=true",
                "model.scorer.candidate_geometry=true", "model.scorer.red_at_front=true",
                "model.scorer.score_weights=3,3,3,3,6", "model.scorer.route_candidates=true"),
    # unit tests
    "tiny": (
        "data.num_waypoints=6", "data.rollout_steps=6", "data.max_agents=4",
        "data.max_polylines=6", "data.points_per_polyline=5", "data.max_eval_boxes=4",
        "model.dim=32", "model.ffn=64", "model.heads=4", "model.encoder.num_queries=4",
        "model.encoder.layers=1", "model.scorer.num_candidates=64",
        "model.scorer.decoder_layers=1", "model.scorer.inducing_points=4",
        "model.flow.layers=1", "train.batch_size=4",
    ),
}

# camera variants: the same horizons and vocabularies, scene queries from the six surround
# images (ResNet-34 backbone, as the NAVSIM baselines) instead of the ground-truth vectors
CAMERA_OVERRIDES = ("model.encoder.kind=camera", "model.encoder.camera.backbone=resnet34")
PRESETS["navsim-camera"] = (*PRESETS["navsim"], *CAMERA_OVERRIDES)
PRESETS["nuscenes-6s-camera"] = (*PRESETS["nuscenes-6s"], *CAMERA_OVERRIDES)
# the SUMO world seen by cameras: its route features and candidate geometry read the vectors
VECTOR_ONLY = ("model.encoder.route_features=true", "model.scorer.candidate_geometry=true",
               "model.scorer.red_at_front=true", "model.scorer.route_candidates=true")
PRESETS["sumo-6s-camera"] = (*(o for o in PRESETS["sumo-6s"] if o not in VECTOR_ONLY),
                             *CAMERA_OVERRIDES)


def preset_config(name: str, overrides: typing.Iterable[str] = ()) -> MomWorldConfig:
    """The defaults with preset `name` and then `overrides` applied."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return apply_overrides(MomWorldConfig(), [*PRESETS[name], *overrides])


def apply_overrides(cfg: Any, overrides: typing.Iterable[str]) -> Any:
    """Apply dotted `key=value` overrides to a nested frozen dataclass (values are converted to
    the field's type; cross-field checks run on the result)."""
    changes: dict[str, str] = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r}: expected key=value, e.g. model.dim=128")
        changes[key.strip()] = value.strip()
    tree: dict[str, Any] = {}
    for key, value in changes.items():
        _check_path(type(cfg), key)
        node = tree
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    try:
        return _rebuild(cfg, tree, "")
    except (ValueError, TypeError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(str(exc)) from exc


def config_diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields where two configs differ."""
    out: list[str] = []
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(va) and dataclasses.is_dataclass(vb):
            out += config_diff(va, vb, name + ".")
        elif va != vb:
            out.append(f"{name} ({va!r} vs {vb!r})")
    return out


@dataclass(frozen=True)
class AblationRow:
    table: str  # "component" | "molwm" | "moflow"
    name: str
    overrides: tuple[str, ...]


def ablation_rows() -> list[AblationRow]:
    """The paper's ablation rows as override sets (Tables component_ablation,
    momentum_mechanism_ablation, moflow_design_ablation), full model last in each table."""
    no_smd = ("model.world.smd=false",)
    no_lwr = (*no_smd, "model.world.lwr=false")
    no_mgrf = ("model.flow.enabled=false", "model.refine.enabled=false")
    no_harf = ("model.refine.enabled=false",)
    rows = [
        AblationRow("component", "base", ("model.world.fwm=false", *no_lwr, *no_mgrf,
                                           "model.flow.conditioning=none")),
        AblationRow("component", "+FWM", (*no_lwr, *no_mgrf)),
        AblationRow("component", "+LWR", (*no_smd, *no_mgrf)),
        AblationRow("component", "+SMD", no_mgrf),
        AblationRow("component", "+MGRF", no_harf),
        AblationRow("component", "+HARF (full)", ()),
    ]
    molwm = {
        "no historical variation": "model.world.historical_variation=false",
        "no horizon embedding in SMD": "model.world.smd_horizon_embedding=false",
        "fixed retention (rho=0.9)": "model.world.learned_retention=false",
        "no momentum proposal (u=0)": "model.world.proposal=false",
        "no reset gate (g=0)": "model.world.reset_gate=false",
        "no horizon embedding in FWM": "model.memory.horizon_embedding=false",
        "no momentum injection in FWM": "model.memory.momentum_injection=false",
        "no temporal aggregation in FWM": "model.memory.temporal_aggregation=false",
    }
    rows += [AblationRow("molwm", k, (v,)) for k, v in molwm.items()]
    rows.append(AblationRow("molwm", "full MoLWM", ()))
    for cond in ("none", "p0", "memory"):
        rows.append(AblationRow("moflow", f"conditioning {cond}",
                                (f"model.flow.conditioning={cond}",)))
    for steps in (1, 2, 8):
        rows.append(AblationRow("moflow", f"{steps} Euler steps",
                                (f"model.flow.euler_steps={steps}",)))
    rows += [
        AblationRow("moflow", "direct replacement", ("model.refine.direct_replacement=true",)),
        AblationRow("moflow", "no residual clipping", ("model.refine.residual_clip=false",)),
        AblationRow("moflow", "no horizon factor", ("model.refine.horizon_factor=false",)),
        AblationRow("moflow", "no learned gate", ("model.refine.learned_gate=false",)),
        AblationRow("moflow", "full MoFlow", ()),
    ]
    return rows


# --- plumbing -------------------------------------------------------------------------------

def _check_path(cls: type, key: str) -> None:
    node: Any = cls
    for i, part in enumerate(key.split(".")):
        if not (isinstance(node, type) and dataclasses.is_dataclass(node)):
            raise ConfigError(f"override {key!r}: {'.'.join(key.split('.')[:i])} has no fields")
        hints = typing.get_type_hints(node)
        if part not in hints:
            names = ", ".join(f.name for f in dataclasses.fields(node))
            raise ConfigError(f"unknown config key {key!r} ({part!r} not one of: {names})")
        node = hints[part]


def _rebuild(obj: Any, tree: dict[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(type(obj))
    kwargs = {}
    for name, value in tree.items():
        full = f"{prefix}{name}"
        if isinstance(value, dict):
            kwargs[name] = _rebuild(getattr(obj, name), value, full + ".")
        else:
            kwargs[name] = _convert(value, hints[name], full)
    return dataclasses.replace(obj, **kwargs)


def _convert(text: Any, tp: Any, key: str) -> Any:
    if not isinstance(text, str):
        return text
    origin = typing.get_origin(tp)
    try:
        if isinstance(tp, type) and issubclass(tp, Enum):
            return tp(text.lower())
        if tp is bool:
            low = text.lower()
            if low in ("true", "1", "yes", "on"):
                return True
            if low in ("false", "0", "no", "off"):
                return False
            raise ValueError(text)
        if tp in (int, float, str):
            return tp(text)
        if origin is tuple:
            (inner, *_) = typing.get_args(tp)
            return tuple(inner(x) for x in text.strip("()[] ").split(",") if x.strip())
    except ValueError:
        choices = ""
        if isinstance(tp, type) and issubclass(tp, Enum):
            choices = f" (choose one of {', '.join(m.value for m in tp)})"
        raise ConfigError(f"{key}={text!r}: not a valid {getattr(tp, '__name__', tp)}"
                          f"{choices}") from None
    raise ConfigError(f"{key}: cannot set fields of type {tp} from the command line")


def _to_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Enum):
        return obj.value
    if isinstance(obj, tuple):
        return list(obj)
    return obj


def _from_plain(cls: type, data: dict[str, Any], prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    unknown = set(data) - set(hints)
    if unknown:
        raise ConfigError(f"unknown config keys: {', '.join(prefix + k for k in sorted(unknown))}")
    kwargs = {}
    for name, value in data.items():
        tp = hints[name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            kwargs[name] = _from_plain(tp, value, f"{prefix}{name}.")
        elif isinstance(tp, type) and issubclass(tp, Enum):
            kwargs[name] = _convert(str(value), tp, prefix + name)
        elif typing.get_origin(tp) is tuple:
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(str(exc)) from exc
