"""The route-ahead features (`model.encoder.route_features`): analytic cases and the model path."""

import math

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.data.batch import MapAttrIndex
from momworld.model.encoder import (ROUTE_FEATURES, ROUTE_LIGHT_FEATURES, ROUTE_SCALE,
                                    ego_route_features, ego_status_features)
from momworld.model.example_inputs import example_batch, example_observation


def _obs(lines, connector, on_route=None, mask=None):
    """An observation (1,) whose first polylines are `lines` (each (P, 2) in the ego frame)."""
    cfg = tiny_config().data
    obs = example_observation(cfg, (1,), torch.Generator().manual_seed(0))
    obs.map_mask[:] = False
    obs.map_attrs[:] = 0.0
    for i, pts in enumerate(lines):
        obs.map_points[0, i] = pts
        obs.map_mask[0, i] = True if mask is None else mask[i]
        obs.map_attrs[0, i, MapAttrIndex.IS_CONNECTOR] = float(connector[i])
        obs.map_attrs[0, i, MapAttrIndex.ON_ROUTE] = 1.0 if on_route is None else on_route[i]
    return obs


def _p():
    return tiny_config().data.points_per_polyline


def _left_turn(x0, y0=0.0, radius=10.0):
    """A quarter circle from (x0, y0) heading +x to (x0 + r, y0 + r) heading +y."""
    a = torch.linspace(0.0, math.pi / 2, _p())
    return torch.stack([x0 + radius * torch.sin(a), y0 + radius * (1 - torch.cos(a))], dim=-1)


def _straight(x0, y0=0.0, length=20.0):
    s = torch.linspace(0.0, length, _p())
    return torch.stack([x0 + s, torch.full_like(s, y0)], dim=-1)


def test_the_junction_ahead_in_the_ego_frame():
    f = ego_route_features(_obs([_left_turn(12.0)], [True]))[0]
    want = torch.tensor([12.0 / ROUTE_SCALE, 0.0, 22.0 / ROUTE_SCALE, 10.0 / ROUTE_SCALE, 1.0])
    torch.testing.assert_close(f[[0, 1, 2, 3, 6]], want, atol=1e-5, rtol=0)
    last_chord = math.pi / 2 - math.pi / (4 * (_p() - 1))  # exit direction, nearly +y
    assert f[4] == pytest.approx(math.cos(last_chord), abs=1e-5)
    assert f[5] == pytest.approx(math.sin(last_chord), abs=1e-5)


def test_nearest_connector_ahead_lanes_and_other_routes_ignored():
    near, far = _left_turn(8.0, y0=-3.0), _straight(30.0)
    lane = _straight(-5.0)
    f = ego_route_features(_obs([far, lane, near], [True, False, True]))[0]
    assert f[0] == pytest.approx(8.0 / ROUTE_SCALE, abs=1e-5)
    assert f[1] == pytest.approx(-3.0 / ROUTE_SCALE, abs=1e-5)
    # the near one off the route, or padding: the far one
    f = ego_route_features(_obs([far, lane, near], [True, False, True],
                                on_route=[1.0, 1.0, 0.0]))[0]
    assert f[0] == pytest.approx(30.0 / ROUTE_SCALE, abs=1e-5)
    f = ego_route_features(_obs([far, lane, near], [True, False, True],
                                mask=[True, True, False]))[0]
    assert f[0] == pytest.approx(30.0 / ROUTE_SCALE, abs=1e-5)


def test_inside_a_connector_counts_one_behind_does_not():
    # the ego is 4 m into a left turn: its start lies behind, its end ahead
    inside = _left_turn(-4.0)
    f = ego_route_features(_obs([inside], [True]))[0]
    assert f[0] == pytest.approx(-4.0 / ROUTE_SCALE, abs=1e-5) and f[-1] == 1.0
    behind = _straight(-30.0, length=20.0)  # ends 10 m behind the ego
    torch.testing.assert_close(ego_route_features(_obs([behind], [True]))[0],
                               torch.zeros(ROUTE_FEATURES))


def test_mirroring_mirrors_the_junction():
    obs = _obs([_left_turn(12.0)], [True])
    f = ego_route_features(obs)[0]
    obs.map_points[..., 1] = -obs.map_points[..., 1]
    g = ego_route_features(obs)[0]
    torch.testing.assert_close(g, f * torch.tensor([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0]))


def test_model_with_route_features_reads_them():
    cfg = tiny_config("model.encoder.route_features=true")
    model = make_model(cfg).eval()
    base = make_model(tiny_config())
    extra = ROUTE_FEATURES
    assert model.encoder.ego_embed[0].in_features == base.encoder.ego_embed[0].in_features + extra
    assert model.scorer.status.in_features == base.scorer.status.in_features + extra
    batch = example_batch(cfg.data, batch_size=2, seed=0)
    obs = batch.inputs.current
    obs.map_attrs[..., MapAttrIndex.IS_CONNECTOR] = 1.0
    obs.map_attrs[..., MapAttrIndex.ON_ROUTE] = 1.0
    status = ego_status_features(obs, False, True)
    assert status.shape[-1] == model.scorer.status.in_features
    assert bool((status[:, -1] == 1.0).all())
    with torch.no_grad():
        before = model(batch).scores.clone()
        obs.map_points[..., 0] += 5.0  # every connector 5 m farther ahead
        after = model(batch).scores
    assert not torch.allclose(before, after)
    both = make_model(tiny_config("model.encoder.route_features=true",
                                  "model.encoder.lane_features=true"))
    assert both.scorer.status.in_features == base.scorer.status.in_features + 3 + extra


def test_camera_encoder_rejects_route_features():
    with pytest.raises(ValueError, match="route_features"):
        tiny_config("model.encoder.route_features=true", "model.encoder.kind=camera")


def test_route_light_is_the_light_of_the_picked_connector():
    near, far = _left_turn(8.0, y0=-3.0), _straight(30.0)
    obs = _obs([far, near], [True, True])
    obs.map_attrs[0, 0, MapAttrIndex.LIGHT_RED] = 1.0  # the far one is red: not the one picked
    obs.map_attrs[0, 1, MapAttrIndex.LIGHT_GREEN] = 1.0
    plain = ego_route_features(obs)[0]
    f = ego_route_features(obs, light=True)[0]
    assert f.shape[-1] == ROUTE_FEATURES + ROUTE_LIGHT_FEATURES
    torch.testing.assert_close(f[:ROUTE_FEATURES], plain)  # the same 7 first
    assert f[-2:].tolist() == [0.0, 0.0]
    obs.map_attrs[0, 1, MapAttrIndex.LIGHT_GREEN] = 0.0
    obs.map_attrs[0, 1, MapAttrIndex.LIGHT_RED] = 1.0
    assert ego_route_features(obs, light=True)[0, -2:].tolist() == [0.0, 1.0]
    obs.map_attrs[0, 1, MapAttrIndex.LIGHT_RED] = 0.0
    obs.map_attrs[0, 1, MapAttrIndex.LIGHT_YELLOW] = 1.0
    assert ego_route_features(obs, light=True)[0, -2:].tolist() == [1.0, 0.0]
    # no connector ahead: all zero, the flags too
    behind = _obs([_straight(-30.0, length=20.0)], [True])
    behind.map_attrs[0, 0, MapAttrIndex.LIGHT_RED] = 1.0
    torch.testing.assert_close(ego_route_features(behind, light=True)[0],
                               torch.zeros(ROUTE_FEATURES + ROUTE_LIGHT_FEATURES))


def test_model_with_route_light_reads_it():
    cfg = tiny_config("model.encoder.route_features=true", "model.encoder.route_light=true")
    model = make_model(cfg).eval()
    plain = make_model(tiny_config("model.encoder.route_features=true"))
    extra = ROUTE_LIGHT_FEATURES
    assert model.encoder.ego_embed[0].in_features == \
        plain.encoder.ego_embed[0].in_features + extra
    assert model.scorer.status.in_features == plain.scorer.status.in_features + extra
    batch = example_batch(cfg.data, batch_size=2, seed=0)
    obs = batch.inputs.current
    obs.map_attrs[..., MapAttrIndex.IS_CONNECTOR] = 1.0
    obs.map_attrs[..., MapAttrIndex.ON_ROUTE] = 1.0
    obs.map_attrs[..., MapAttrIndex.LIGHT_RED] = 0.0
    status = ego_status_features(obs, False, True, True)
    assert status.shape[-1] == model.scorer.status.in_features
    assert bool((status[:, -1] == 0.0).all())
    obs.map_attrs[..., MapAttrIndex.LIGHT_RED] = 1.0  # every connector red
    assert bool((ego_status_features(obs, False, True, True)[:, -1] == 1.0).all())
    with torch.no_grad():
        scores = model(batch).scores
    assert scores.isfinite().all()


def test_route_light_needs_route_features():
    with pytest.raises(ValueError, match="route_light"):
        tiny_config("model.encoder.route_light=true")
