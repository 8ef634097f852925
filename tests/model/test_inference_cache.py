"""Scene-independent constants cached for inference (the horizon embedding, the flow's time
term): plans bitwise those of the uncached call, recomputed after a parameter changes; the
streaming planner's frame checked once, with the same errors."""

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.data.batch import PlannerInputs
from momworld.model import ModelInputError, StreamingPlanner
from momworld.model.cache import InferenceCache
from momworld.model.example_inputs import example_batch
from momworld.model.validation import check_inputs


@pytest.fixture
def uncached():
    def run(fn):
        InferenceCache.enabled = False
        try:
            return fn()
        finally:
            InferenceCache.enabled = True
    return run


def test_cached_plans_are_bitwise_the_uncached_ones(uncached):
    cfg = tiny_config()
    model = make_model(cfg, seed=2, perturb=0.05).eval()
    frames = [example_batch(cfg.data, 1, seed=s).inputs.current for s in range(4)]

    def drive():
        planner = StreamingPlanner(model)
        with torch.inference_mode():
            return [planner.step(f, time=0.5 * i).clone() for i, f in enumerate(frames)]

    cached = drive()
    plain = uncached(drive)
    assert all(torch.equal(a, b) for a, b in zip(cached, plain, strict=True))


def test_cache_recomputes_after_a_parameter_changes(uncached):
    cfg = tiny_config()
    model = make_model(cfg, seed=2).eval()
    emb = model.world.horizon_embedding
    with torch.no_grad():
        first = emb(6, 0.5)
        assert emb(6, 0.5) is first  # cached
        emb.proj.weight.add_(0.1)  # as an optimiser step changes it, in place
        second = emb(6, 0.5)
        assert torch.equal(second, uncached(lambda: emb(6, 0.5)))
    assert not torch.equal(first, second)
    with torch.enable_grad():
        assert emb(6, 0.5).requires_grad  # never cached with gradients on


def test_a_frame_that_is_its_own_history_is_checked_once_with_the_same_errors():
    cfg = tiny_config()
    obs = example_batch(cfg.data, 1, seed=0).inputs.current
    obs.agents[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="inputs.current.agents: contains NaN"):
        check_inputs(PlannerInputs(obs, obs, torch.zeros(1)), cfg)
    good = example_batch(cfg.data, 1, seed=1).inputs.current
    with pytest.raises(ModelInputError, match="inputs.history_valid"):
        check_inputs(PlannerInputs(good, good, torch.zeros(2)), cfg)
    check_inputs(PlannerInputs(good, good, torch.zeros(1)), cfg)
