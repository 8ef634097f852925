"""The ego-in-lane features (`model.encoder.lane_features`): analytic cases and the model path."""

import math

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.data.batch import MapAttrIndex
from momworld.model.encoder import LANE_OFFSET_SCALE, ego_lane_features, ego_status_features
from momworld.model.example_inputs import example_batch, example_observation


def _obs_with_lanes(lanes, on_route=None, mask=None):
    """An observation (1,) whose first polylines are `lanes` (each (P, 2) in the ego frame)."""
    cfg = tiny_config().data
    obs = example_observation(cfg, (1,), torch.Generator().manual_seed(0))
    obs.map_mask[:] = False
    obs.map_attrs[:] = 0.0
    for i, pts in enumerate(lanes):
        obs.map_points[0, i] = pts
        obs.map_mask[0, i] = True if mask is None else mask[i]
        obs.map_attrs[0, i, MapAttrIndex.ON_ROUTE] = 1.0 if on_route is None else on_route[i]
    return obs


def _line(p, y0=0.0, angle=0.0, x0=-10.0, length=40.0):
    """A straight lane centre line through (x0, y0) at `angle` (rad), p points."""
    s = torch.linspace(0.0, length, p)
    return torch.stack([x0 + s * math.cos(angle), y0 + s * math.sin(angle)], dim=-1)


def _p():
    return tiny_config().data.points_per_polyline


def test_offset_sign_and_scale():
    # lane centre line 1 m to the ego's right (y = -1): the ego sits 1 m left of it
    f = ego_lane_features(_obs_with_lanes([_line(_p(), y0=-1.0)]))[0]
    torch.testing.assert_close(f, torch.tensor([1.0 / LANE_OFFSET_SCALE, 0.0, 1.0]))
    f = ego_lane_features(_obs_with_lanes([_line(_p(), y0=0.7)]))[0]
    assert f[0] == pytest.approx(-0.7 / LANE_OFFSET_SCALE, abs=1e-5)


def test_heading_error_is_ego_minus_lane():
    # the lane turns 0.1 rad to the left of the ego's heading: the ego points 0.1 rad right
    lane = _line(_p(), y0=0.0, angle=0.1, x0=0.0)
    lane = lane - lane[_p() // 2]  # the ego (origin) on the line
    f = ego_lane_features(_obs_with_lanes([lane]))[0]
    assert f[1] == pytest.approx(-0.1, abs=1e-5) and abs(float(f[0])) < 1e-5 and f[2] == 1.0


def test_nearest_route_lane_wins_and_off_route_lanes_are_ignored():
    p = _p()
    near, far = _line(p, y0=-0.5), _line(p, y0=3.0)
    f = ego_lane_features(_obs_with_lanes([far, near]))[0]
    assert f[0] == pytest.approx(0.5 / LANE_OFFSET_SCALE, abs=1e-5)
    f = ego_lane_features(_obs_with_lanes([far, near], on_route=[1.0, 0.0]))[0]
    assert f[0] == pytest.approx(-3.0 / LANE_OFFSET_SCALE, abs=1e-5)
    f = ego_lane_features(_obs_with_lanes([far, near], mask=[True, False]))[0]
    assert f[0] == pytest.approx(-3.0 / LANE_OFFSET_SCALE, abs=1e-5)


def test_no_lane_within_reach_gives_zeros():
    p = _p()
    torch.testing.assert_close(ego_lane_features(_obs_with_lanes([_line(p, y0=9.0)]))[0],
                               torch.zeros(3))
    torch.testing.assert_close(
        ego_lane_features(_obs_with_lanes([_line(p, y0=0.5)], on_route=[0.0]))[0], torch.zeros(3))
    # a degenerate polyline (all points equal) has no direction: not a lane
    torch.testing.assert_close(
        ego_lane_features(_obs_with_lanes([torch.zeros(p, 2)]))[0], torch.zeros(3))


def test_beyond_the_end_of_a_lane_measures_to_its_end():
    # the lane ends 3 m behind the ego, on its centre line: 3 m away, offset 0
    lane = _line(_p(), y0=0.0, x0=-23.0, length=20.0)
    f = ego_lane_features(_obs_with_lanes([lane]))[0]
    assert abs(float(f[0])) < 1e-5 and f[2] == 1.0


def test_mirroring_negates_offset_and_heading():
    obs = example_observation(tiny_config().data, (64,), torch.Generator().manual_seed(3))
    obs.map_points[..., 1] += torch.linspace(-2, 2, 64)[:, None, None]
    f = ego_lane_features(obs)
    obs.map_points[..., 1] = -obs.map_points[..., 1]
    g = ego_lane_features(obs)
    assert f[:, 2].sum() > 10  # most observations have a route lane near the ego
    torch.testing.assert_close(g, f * torch.tensor([-1.0, -1.0, 1.0]))


def test_model_with_lane_features_reads_them():
    cfg = tiny_config("model.encoder.lane_features=true")
    model = make_model(cfg).eval()
    base = make_model(tiny_config())
    assert model.encoder.ego_embed[0].in_features == base.encoder.ego_embed[0].in_features + 3
    assert model.scorer.status.in_features == base.scorer.status.in_features + 3
    batch = example_batch(cfg.data, batch_size=2, seed=0)
    status = ego_status_features(batch.inputs.current, True)
    assert status.shape[-1] == model.scorer.status.in_features
    with torch.no_grad():
        before = model(batch).scores.clone()
        batch.inputs.current.map_points[..., 1] += 0.5  # every lane 0.5 m to the left
        after = model(batch).scores
    assert not torch.allclose(before, after)


def test_camera_encoder_rejects_lane_features():
    with pytest.raises(ValueError, match="lane_features"):
        tiny_config("model.encoder.lane_features=true", "model.encoder.kind=camera")
