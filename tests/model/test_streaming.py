"""The streaming planner: history one interval back by time at any call rate, input checks,
float64 inputs, and loading a run folder."""

import numpy as np
import pytest
import torch

from conftest import make_model, tiny_config
from momworld.data.features import ObservationArrays
from momworld.model import CheckpointError, ModelInputError, StreamingPlanner, load_planner
from momworld.model.example_inputs import example_batch


@pytest.fixture(scope="module")
def cfg():
    return tiny_config()


@pytest.fixture(scope="module")
def model(cfg):
    return make_model(cfg, perturb=0.05).eval()


def _frames(cfg, count):
    return [example_batch(cfg.data, 1, seed=s).inputs.current for s in range(count)]


def _expected(model, current, history):
    """The plan of `current` with `history` as its history frame (None: v_t = 0)."""
    with torch.no_grad():
        q = model.encode(current)
        prev = q if history is None else model.encode(history)
        valid = torch.full((1,), float(history is not None))
        return model.plan(current, q, prev, valid).refined_plan


def _used_history(planner, model, frames, k, times):
    """Index of the frame whose queries call k used (None: v_t = 0)."""
    if planner.last_valid.tolist() == [0.0]:
        return None
    for j in range(k):
        if torch.allclose(planner.last_output.refined_plan, _expected(model, frames[k],
                                                                        frames[j])):
            return j
    raise AssertionError(f"call {k} at {times[k]} used no earlier frame")


def test_at_10hz_history_is_one_interval_back(cfg, model):
    assert cfg.data.history_interval == pytest.approx(0.5)
    frames = _frames(cfg, 9)
    times = [0.1 * k for k in range(9)]  # float round-off included (0.30000000000000004)
    planner = StreamingPlanner(model)
    used = []
    for k, (frame, t) in enumerate(zip(frames, times)):
        planner.step(frame, time=t)
        used.append(_used_history(planner, model, frames, k, times))
    assert used[:5] == [None] * 5  # the first interval: no history yet
    assert used[5:] == [0, 1, 2, 3]  # the 6th call (t = 0.5) uses call 1 (t = 0.0)


def test_at_2hz_history_is_the_previous_call(cfg, model):
    frames = _frames(cfg, 4)
    planner = StreamingPlanner(model)
    for k, frame in enumerate(frames):
        plan = planner.step(frame, time=100.0 + 0.5 * k)
        want = _expected(model, frame, frames[k - 1] if k else None)
        torch.testing.assert_close(plan, want)
    assert planner.last_valid.tolist() == [1.0]


def test_a_gap_or_a_clock_going_back_resets(cfg, model):
    frames = _frames(cfg, 6)
    planner = StreamingPlanner(model)
    for k in range(3):
        planner.step(frames[k], time=0.1 * k)
    planner.step(frames[3], time=0.95)  # a gap: nothing 0.5 s before
    assert planner.last_valid.tolist() == [0.0]
    planner.step(frames[4], time=1.45)  # one interval after the call at 0.95
    torch.testing.assert_close(planner.last_output.refined_plan,
                               _expected(model, frames[4], frames[3]))
    planner.step(frames[5], time=0.5)  # the clock went back: a new scene
    assert planner.last_valid.tolist() == [0.0]
    assert len(planner._calls) == 1


def test_no_time_means_one_interval_after_the_previous_call(cfg, model):
    frames = _frames(cfg, 2)
    planner = StreamingPlanner(model)
    planner.step(frames[0])
    planner.step(frames[1])
    torch.testing.assert_close(planner.last_output.refined_plan,
                               _expected(model, frames[1], frames[0]))


def test_float64_numpy_and_unbatched_inputs_are_converted(cfg, model):
    frame = _frames(cfg, 1)[0]
    want = _expected(model, frame, None)
    as64 = type(frame)(**{k: (v.double() if v.is_floating_point() else v)
                          for k, v in vars(frame).items()})
    torch.testing.assert_close(StreamingPlanner(model).step(as64, time=0.0), want)
    arrays = ObservationArrays(**{k: v[0].numpy().astype(np.float64) if v.is_floating_point()
                                  else v[0].numpy() for k, v in vars(frame).items()})
    torch.testing.assert_close(StreamingPlanner(model).step(arrays, time=0.0), want)


def test_step_checks_inputs_against_the_config(cfg, model):
    frame = _frames(cfg, 1)[0]
    other = example_batch(tiny_config("data.max_agents=5").data, 1).inputs.current
    with pytest.raises(ModelInputError, match="data.max_agents"):
        StreamingPlanner(model).step(other, time=0.0)
    frame.ego_status[0, 0] = float("nan")
    with pytest.raises(ValueError, match="ego_status: contains NaN"):
        StreamingPlanner(model).step(frame, time=0.0)
    bad = type(frame)(**{k: (v.float() if k == "command" else v) for k, v in vars(frame).items()})
    with pytest.raises(ModelInputError, match="observation.command: expected integer"):
        StreamingPlanner(model).step(bad, time=0.0)


def test_load_planner_from_a_run_folder(cfg, model, tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoints/last"):
        load_planner(tmp_path)
    (tmp_path / "checkpoints").mkdir()
    model.save(tmp_path / "checkpoints" / "last.safetensors")
    planner = StreamingPlanner.from_run(tmp_path)
    frame = _frames(cfg, 1)[0]
    torch.testing.assert_close(planner.step(frame, time=0.0), _expected(model, frame, None))
    assert planner.interval == cfg.data.history_interval
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_planner(tmp_path / "missing.safetensors")


def test_a_run_loads_with_other_inference_settings_only(cfg, model, tmp_path):
    from momworld.config import apply_overrides
    from momworld.model.planner import MomWorld

    (tmp_path / "checkpoints").mkdir()
    model.save(tmp_path / "checkpoints" / "last.safetensors")
    settings = ("model.scorer.score_weights=3,3,3,3,6", "model.scorer.imitation_weight=2")
    planner = load_planner(tmp_path, inference=settings)
    scorer = planner.config.model.scorer
    assert scorer.score_weights == (3.0, 3.0, 3.0, 3.0, 6.0) and scorer.imitation_weight == 2.0
    # the same weights under the changed score: the plan of a model built that way
    twin = MomWorld(apply_overrides(cfg, settings), model.vocab).eval()
    twin.load_state_dict(model.state_dict())
    frame = _frames(cfg, 1)[0]
    torch.testing.assert_close(planner.step(frame, time=0.0), _expected(twin, frame, None))
    with pytest.raises(ValueError, match="model.dim is not an inference setting"):
        load_planner(tmp_path, inference=("model.dim=64",))
    with pytest.raises(ValueError, match="score_weights needs 5 values"):
        load_planner(tmp_path, inference=("model.scorer.score_weights=1,2",))
