"""Checkpoints: weights as safetensors, the config as JSON beside them (`<name>.json`) and
inside the safetensors metadata. Loading a checkpoint into another config is an error that
names the differing fields."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors import safe_open
from safetensors.torch import load_file, save

from momworld.data.scene_io import atomic_write_bytes
from momworld.model.validation import ModelInputError

__all__ = ["CheckpointError", "checkpoint_of", "config_path", "load_model", "load_weights",
           "save_model"]


class CheckpointError(ModelInputError):
    """A checkpoint is missing, unreadable or belongs to another configuration."""


def config_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def checkpoint_of(path: str | Path) -> Path:
    """The checkpoint file of `path`: a `.safetensors` file itself, or for a run folder the
    checkpoint its validation may honestly pick. `checkpoints/best.safetensors` is chosen by
    validation loss; when that validation ran on held-out networks (the default val split, i.e.
    the networks every evaluator then reports on) picking it would be selection on the test set,
    so such a folder resolves to `checkpoints/last.safetensors`. Only a run that validated on a
    selection split of its training networks (`train.select_networks > 0`) resolves to `best`.
    Name the file itself to load another one."""
    path = Path(path)
    if path.is_dir():
        names = ("best", "last") if _selects_on_training_networks(path) else ("last",)
        for name in names:
            candidate = path / "checkpoints" / f"{name}.safetensors"
            if candidate.is_file():
                return candidate
        raise CheckpointError(f"{path}: no " + " or ".join(f"checkpoints/{n}.safetensors"
                                                            for n in names) + " "
                              "(train one with `momworld train`)")
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    return path


def _selects_on_training_networks(run: Path) -> bool:
    """Whether the run folder's validation (hence its `best` checkpoint) used a selection split
    of training networks, from the `run.json` written at the start of training."""
    try:
        config = json.loads((run / "run.json").read_text())["config"]
        return int(config["train"]["select_networks"]) > 0
    except (OSError, ValueError, KeyError, TypeError):
        return False


# the settings a trained model may be loaded with other values of: how S_i ranks the candidates,
# which candidates it ranks beside the vocabulary, the inference precision and how closed-loop
# driving hands its plans to the tracker; none of them changes a weight's shape or what the
# heads learnt
INFERENCE_KEYS = ("model.scorer.imitation_weight", "model.scorer.score_weights",
                  "model.scorer.prior_correction", "model.scorer.precision",
                  "model.scorer.rescore_top", "model.scorer.inference_chunk",
                  "model.scorer.route_candidates", "model.scorer.route_lane_change",
                  "model.control.compensation")


def inference_config(config, overrides):
    """`config` with the inference-only `overrides` ("key=value", keys in `INFERENCE_KEYS`)
    applied; ValueError naming the key for any other key or a bad value."""
    from momworld.config import ConfigError, apply_overrides

    overrides = list(overrides)
    for item in overrides:
        key = item.partition("=")[0].strip()
        if key not in INFERENCE_KEYS:
            raise ValueError(f"{item!r}: {key} is not an inference setting of a trained model "
                             f"(one of {', '.join(INFERENCE_KEYS)}); others need retraining")
    try:
        return apply_overrides(config, overrides) if overrides else config
    except ConfigError as exc:
        raise ValueError(str(exc)) from None


def load_weights(path: str | Path, map_location: str | torch.device = "cpu",
                 inference: tuple[str, ...] = ()):
    """The trained model of a run folder or a `.safetensors` checkpoint, in eval mode;
    `inference`: overrides of its inference settings (`inference_config`)."""
    return load_model(checkpoint_of(path), map_location=map_location,
                      inference=inference).eval()


def save_model(model, path: str | Path) -> None:
    """Write `path` (safetensors) and `config_path(path)` (JSON), each atomically."""
    path = Path(path)
    text = model.config.to_json()
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    atomic_write_bytes(path, save(tensors, metadata={"momworld_config": text}))
    atomic_write_bytes(config_path(path), text.encode())


def _read_config(path: Path):
    from momworld.config import ConfigError, MomWorldConfig

    cfg_file = config_path(path)
    if not cfg_file.exists():
        raise CheckpointError(f"{cfg_file}: config JSON missing beside checkpoint {path}")
    try:
        config = MomWorldConfig.from_json(cfg_file.read_text())
    except (ConfigError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{cfg_file}: not a valid MomWorld config ({exc})") from exc
    _check_stored_config(path, config)
    return config


def _check_stored_config(path: Path, config) -> None:
    """The config saved inside the safetensors metadata must equal the JSON beside it in its
    model and data parts (a JSON copied from another run or preset would rebuild another
    model around these weights, or plan on another time grid)."""
    from momworld.config import ConfigError, MomWorldConfig, config_diff

    try:
        with safe_open(str(path), "pt") as fh:
            text = (fh.metadata() or {}).get("momworld_config")
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{path}: cannot read safetensors ({exc})") from exc
    if text is None:
        return  # written without it: the JSON is all there is
    try:
        stored = MomWorldConfig.from_json(text)
    except (ConfigError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: its stored config is not a valid MomWorld config "
                              f"({exc})") from exc
    diff = config_diff(stored.model, config.model, "model.") + \
        config_diff(stored.data, config.data, "data.")
    if diff:
        raise CheckpointError(f"{config_path(path)}: not the config {path.name} was saved with "
                              f"(another run or preset); differs in: {'; '.join(diff[:4])}")


def load_model(path: str | Path, config=None,
               map_location: str | torch.device = "cpu", inference: tuple[str, ...] = ()):
    """Rebuild the model of checkpoint `path`. With `config`, it must equal the checkpoint's
    model/data configuration (training settings may differ). `inference`: overrides of the
    inference settings (`inference_config`; ValueError for any other key)."""
    from momworld.config import MomWorldConfig, config_diff
    from momworld.model.planner import MomWorld

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint not found")
    saved = _read_config(path)
    if config is not None:
        diff = config_diff(saved.model, config.model, "model.") + \
            config_diff(saved.data, config.data, "data.")
        if diff:
            raise CheckpointError(f"{path}: checkpoint was trained with another config; "
                                  f"differs in: {'; '.join(diff)}")
        saved = MomWorldConfig(saved.data, saved.model, config.train)
    saved = inference_config(saved, inference)
    try:
        state = load_file(str(path), device=str(map_location))
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{path}: cannot read safetensors ({exc})") from exc
    if "vocab" not in state:
        raise CheckpointError(f"{path}: no 'vocab' tensor; not a MomWorld checkpoint")
    model = MomWorld(saved, state["vocab"])
    expected = model.state_dict()
    from momworld.model.planner import OPTIONAL_BUFFERS

    missing = sorted(set(expected) - set(state) - set(OPTIONAL_BUFFERS))
    extra = sorted(set(state) - set(expected))
    wrong = [k for k in expected if k in state and state[k].shape != expected[k].shape]
    if missing or extra or wrong:
        raise CheckpointError(f"{path}: weights do not match its config "
                              f"(missing {missing[:3]}, unexpected {extra[:3]}, "
                              f"wrong shape {wrong[:3]})")
    model.load_state_dict(state)
    return model.to(map_location)
