"""Model test fixtures: the `tiny` preset, an arc vocabulary, random-but-valid batches."""

from __future__ import annotations

import pytest
import torch

from momworld.config import MomWorldConfig, preset_config
from momworld.model.example_inputs import arc_vocabulary, example_batch
from momworld.model.planner import MomWorld


def tiny_config(*overrides: str) -> MomWorldConfig:
    return preset_config("tiny", overrides)


def tiny_vocab(cfg: MomWorldConfig) -> torch.Tensor:
    return arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                          cfg.data.waypoint_interval, seed=1)


def make_model(cfg: MomWorldConfig, seed: int = 0, perturb: float = 0.0) -> MomWorld:
    """A model with a fixed seed; `perturb` adds seeded noise to every parameter (so that
    initial values such as rho = 0.9 everywhere stop hiding differences)."""
    torch.manual_seed(seed)
    model = MomWorld(cfg, tiny_vocab(cfg))
    if perturb:
        g = torch.Generator().manual_seed(seed + 1)
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn(p.shape, generator=g) * perturb)
    return model


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def cfg() -> MomWorldConfig:
    return tiny_config()


@pytest.fixture
def batch(cfg):
    return example_batch(cfg.data, batch_size=3, num_candidates=cfg.model.scorer.num_candidates,
                         seed=0)


@pytest.fixture
def model(cfg) -> MomWorld:
    return make_model(cfg)
