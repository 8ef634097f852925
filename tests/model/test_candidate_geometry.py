"""Candidate geometry (`model.scorer.candidate_geometry`): analytic cases and the model path."""

import math

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.data.batch import MapAttrIndex
from momworld.data.schema import AgentIndex
from momworld.metrics.ego_box import EGO_LENGTH, EGO_WIDTH
from momworld.model.candidate_geometry import (CLEARANCE_SCALE, DIST_SCALE, GeometryIndex,
                                               candidate_geometry, geometry_feature_count)
from momworld.model.example_inputs import example_batch, example_observation

G = GeometryIndex
BASE = len(G) - 1  # columns without `clearance_min`
INTERVAL = 0.5


def _obs(lines, connector=None, on_route=None, width=3.5, limit=15.0, red=None):
    """An observation (1,) whose first polylines are `lines` (each (P, 2) in the ego frame),
    no agents."""
    cfg = tiny_config().data
    obs = example_observation(cfg, (1,), torch.Generator().manual_seed(0))
    obs.map_mask[:] = False
    obs.map_attrs[:] = 0.0
    obs.agent_mask[:] = False
    for i, pts in enumerate(lines):
        obs.map_points[0, i] = pts
        obs.map_mask[0, i] = True
        obs.map_attrs[0, i, MapAttrIndex.IS_CONNECTOR] = float(bool(connector and connector[i]))
        obs.map_attrs[0, i, MapAttrIndex.ON_ROUTE] = 1.0 if on_route is None else on_route[i]
        obs.map_attrs[0, i, MapAttrIndex.WIDTH] = width
        obs.map_attrs[0, i, MapAttrIndex.SPEED_LIMIT] = limit
        obs.map_attrs[0, i, MapAttrIndex.LIGHT_RED] = float(bool(red and red[i]))
    return obs


def _straight(x0=-20.0, y0=0.0, length=80.0):
    s = torch.linspace(0.0, length, tiny_config().data.points_per_polyline)
    return torch.stack([x0 + s, torch.full_like(s, y0)], dim=-1)


def _candidate(speed=10.0, y=0.0, heading=0.0, steps=6):
    """(1, T, 3): constant speed along +x at lateral offset y (the first waypoint at one
    interval); heading as given."""
    x = speed * INTERVAL * torch.arange(1, steps + 1, dtype=torch.float32)
    return torch.stack([x, torch.full_like(x, y), torch.full_like(x, heading)], dim=-1)[None]


def _features(cand, obs):
    g = candidate_geometry(cand, obs, INTERVAL)
    return g.view(g.shape[0], cand.shape[0], cand.shape[1], BASE)


def test_on_the_lane_off_it_and_across_it():
    obs = _obs([_straight()])
    on = _features(_candidate(), obs)[0, 0]
    torch.testing.assert_close(on[:, G.LANE_DIST], torch.zeros(6), atol=1e-4, rtol=0)
    torch.testing.assert_close(on[:, G.OUTSIDE], torch.zeros(6), atol=1e-4, rtol=0)
    torch.testing.assert_close(on[:, G.ALIGN], torch.ones(6), atol=1e-5, rtol=0)
    off = _features(_candidate(y=4.0), obs)[0, 0]
    torch.testing.assert_close(off[:, G.LANE_DIST], torch.full((6,), 4.0 / DIST_SCALE),
                               atol=1e-4, rtol=0)
    torch.testing.assert_close(off[:, G.OUTSIDE], torch.full((6,), (4.0 - 1.75) / DIST_SCALE),
                               atol=1e-4, rtol=0)
    across = _features(_candidate(heading=math.pi / 2), obs)[0, 0]
    torch.testing.assert_close(across[:, G.ALIGN], torch.zeros(6), atol=1e-5, rtol=0)
    against = _features(_candidate(heading=math.pi), obs)[0, 0]
    torch.testing.assert_close(against[:, G.ALIGN], -torch.ones(6), atol=1e-5, rtol=0)
    far = _features(_candidate(y=30.0), obs)[0, 0]  # capped
    assert bool((far[:, G.LANE_DIST] == 3.0).all()) and bool((far[:, G.OUTSIDE] == 3.0).all())


def test_route_distance_reads_only_route_lines():
    obs = _obs([_straight(y0=0.0), _straight(y0=3.5)], on_route=[0.0, 1.0])
    f = _features(_candidate(), obs)[0, 0]
    torch.testing.assert_close(f[:, G.LANE_DIST], torch.zeros(6), atol=1e-4, rtol=0)
    torch.testing.assert_close(f[:, G.ROUTE_DIST], torch.full((6,), 3.5 / DIST_SCALE),
                               atol=1e-4, rtol=0)
    none = _features(_candidate(), _obs([_straight()], on_route=[0.0]))[0, 0]
    assert bool((none[:, G.ROUTE_DIST] == 3.0).all())


def test_red_connector_and_speed_over_the_limit():
    obs = _obs([_straight(x0=-20.0, length=30.0), _straight(x0=10.0, length=60.0)],
               connector=[False, True], red=[False, True], limit=10.0)
    f = _features(_candidate(speed=16.0), obs)[0, 0]  # x = 8, 16, 24, ...
    assert f[0, G.RED] == 0.0 and bool((f[1:, G.RED] == 1.0).all())
    torch.testing.assert_close(f[:, G.OVER_LIMIT], torch.full((6,), 0.6), atol=1e-4, rtol=0)
    beside = _features(_candidate(speed=16.0, y=3.0), obs)[0, 0]  # outside its half width
    assert bool((beside[:, G.RED] == 0.0).all())


def test_red_at_front_flags_a_plan_whose_front_crosses_the_line():
    # the red connector starts at x = 10; a stop with the centre 1 m short of it leaves the
    # front (half a car length ahead) about 1 m across
    obs = _obs([_straight(x0=-20.0, length=30.0), _straight(x0=10.0, length=60.0)],
               connector=[False, True], red=[False, True])
    x = torch.tensor([5.0, 7.0, 9.0, 9.0, 9.0, 12.0])  # creeps up, stands, goes in
    cand = torch.stack([x, torch.zeros(6), torch.zeros(6)], -1)[None]
    centre = candidate_geometry(cand, obs, INTERVAL).view(6, BASE)[:, G.RED]
    front = candidate_geometry(cand, obs, INTERVAL, red_at_front=True).view(6, BASE)[:, G.RED]
    assert centre.tolist() == [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    assert 7.0 + 0.5 * EGO_LENGTH < 10.0 < 9.0 + 0.5 * EGO_LENGTH
    assert front.tolist() == [0.0, 0.0, 1.0, 1.0, 1.0, 1.0]
    # backing away from the line (heading +x, moving -x) keeps the front behind it
    back = torch.stack([10.0 - x - 0.5 * EGO_LENGTH - 0.2, torch.zeros(6), torch.zeros(6)], -1)
    away = candidate_geometry(back[None], obs, INTERVAL, red_at_front=True)
    assert float(away.view(6, BASE)[:, G.RED].sum()) == 0.0
    cfg = tiny_config("model.scorer.candidate_geometry=true", "model.scorer.red_at_front=true")
    assert cfg.model.scorer.red_at_front
    with pytest.raises(ValueError, match="red_at_front"):
        tiny_config("model.scorer.red_at_front=true")


def test_red_is_the_light_of_the_routes_connector():
    route = _straight(x0=10.0, y0=0.5, length=60.0)  # the ego's connector, red
    crossing = _straight(x0=10.0, y0=0.0, length=60.0)  # nearer, green, another route's
    obs = _obs([route, crossing], connector=[True, True], on_route=[1.0, 0.0], red=[True, False])
    f = _features(_candidate(speed=16.0), obs)[0, 0]
    assert bool((f[1:, G.RED] == 1.0).all())
    obs = _obs([route, crossing], connector=[True, True], on_route=[0.0, 1.0], red=[True, False])
    assert bool((_features(_candidate(speed=16.0), obs)[0, 0, :, G.RED] == 0.0).all())


def test_clearance_to_a_stopped_and_a_following_agent():
    obs = _obs([_straight()])
    obs.agent_mask[0, 0] = True
    obs.agents[0, 0] = 0.0
    obs.agents[0, 0, AgentIndex.X] = 30.0
    obs.agents[0, 0, AgentIndex.LENGTH], obs.agents[0, 0, AgentIndex.WIDTH] = 4.0, 1.8
    f = _features(_candidate(speed=10.0), obs)[0, 0]  # x = 5, 10, ..., 30
    lon = (30.0 - torch.tensor([5.0, 10, 15, 20, 25, 30])).abs() - 0.5 * (EGO_LENGTH + 4.0)
    want = lon.clamp(min=-0.5 * (EGO_WIDTH + 1.8))  # overlapping: the lateral gap is larger
    torch.testing.assert_close(f[:, G.CLEARANCE],
                               (want / CLEARANCE_SCALE).clamp(-1.0, 2.0), atol=1e-4, rtol=0)
    obs.agents[0, 0, AgentIndex.VX] = 10.0  # drives on at the candidate's speed: a steady gap
    f = _features(_candidate(speed=10.0), obs)[0, 0]
    gap = (30.0 - 0.5 * (EGO_LENGTH + 4.0)) / CLEARANCE_SCALE
    torch.testing.assert_close(f[:, G.CLEARANCE], torch.full((6,), min(gap, 2.0)), atol=1e-4,
                               rtol=0)
    obs.agent_mask[0, 0] = False
    assert bool((_features(_candidate(), obs)[0, 0, :, G.CLEARANCE] == 2.0).all())


def test_clearance_min_keeps_a_collision_once_entered():
    obs = _obs([_straight()])
    obs.agent_mask[0, 0] = True
    obs.agents[0, 0] = 0.0
    obs.agents[0, 0, AgentIndex.X] = 15.0  # stopped, passed through at x = 15
    obs.agents[0, 0, AgentIndex.LENGTH], obs.agents[0, 0, AgentIndex.WIDTH] = 4.0, 1.8
    cand = _candidate(speed=10.0)  # x = 5, 10, ..., 30
    g = candidate_geometry(cand, obs, INTERVAL, clearance_min=True).view(6, len(G))
    gap = g[:, G.CLEARANCE]
    assert float(gap[-1]) > 0.0 > float(gap[2])  # through the box and out beyond it
    torch.testing.assert_close(g[:, G.CLEARANCE_MIN], torch.cummin(gap, 0).values)
    assert float(g[-1, G.CLEARANCE_MIN]) < 0.0
    # the other columns are those of the features without it
    torch.testing.assert_close(g[:, :BASE], candidate_geometry(cand, obs, INTERVAL).view(6, BASE))
    cfg = tiny_config("model.scorer.candidate_geometry=true", "model.scorer.clearance_min=true")
    model = make_model(cfg)
    assert model.scorer.geometry[0].in_features == cfg.data.num_waypoints * len(G) \
        == geometry_feature_count(cfg.data.num_waypoints, clearance_min=True)
    with torch.no_grad():
        assert model.eval()(example_batch(cfg.data, batch_size=2, seed=0)).scores.isfinite().all()
    with pytest.raises(ValueError, match="clearance_min"):
        tiny_config("model.scorer.clearance_min=true")


def test_nearest_segment_search_matches_all_pairs():
    cfg = tiny_config().data
    obs = example_observation(cfg, (3,), torch.Generator().manual_seed(3))
    cand = torch.randn(40, 6, 3, generator=torch.Generator().manual_seed(4)) * 15.0
    f = _features(cand, obs)
    pts = obs.map_points  # (B, L, P, 2)
    a, d = pts[:, :, :-1].flatten(1, 2), torch.diff(pts, dim=2).flatten(1, 2)
    ok = obs.map_mask[:, :, None].expand(-1, -1, pts.shape[2] - 1).flatten(1)
    xy = cand[..., :2].reshape(1, -1, 2)
    rel = xy[:, :, None] - a[:, None]
    t = ((rel * d[:, None]).sum(-1) / (d * d).sum(-1).clamp(min=1e-6)[:, None]).clamp(0, 1)
    dist = (rel - t[..., None] * d[:, None]).norm(dim=-1)
    dist = torch.where(ok[:, None], dist, torch.full_like(dist, float("inf"))).min(-1).values
    want = (dist / DIST_SCALE).clamp(max=3.0).view(3, 40, 6)
    close = (f[..., G.LANE_DIST] - want).abs() < 1e-3
    assert close.float().mean() > 0.97


def test_mirroring_keeps_the_geometry_of_mirrored_candidates():
    obs = _obs([_straight(y0=2.0)])
    cand = _candidate(y=-1.0, heading=0.2)
    f = _features(cand, obs)
    obs.map_points[..., 1] = -obs.map_points[..., 1]
    mirrored = cand * torch.tensor([1.0, -1.0, -1.0])
    torch.testing.assert_close(_features(mirrored, obs), f, atol=1e-4, rtol=0)


def test_model_reads_the_geometry():
    cfg = tiny_config("model.scorer.candidate_geometry=true")
    model = make_model(cfg).eval()
    assert model.scorer.geometry[0].in_features == geometry_feature_count(cfg.data.num_waypoints)
    assert make_model(tiny_config()).scorer.geometry is None
    batch = example_batch(cfg.data, batch_size=2, seed=0)
    with torch.no_grad():
        before = model(batch).scores.clone()
        model.scorer.geometry[-1].weight.zero_()  # the geometry term reduced to its bias
        model.scorer.geometry[-1].bias.zero_()
        assert not torch.allclose(before, model(batch).scores)
    model = make_model(cfg).train()
    total, _ = model.loss(batch, model(batch))
    total.backward()
    assert float(model.scorer.geometry[0].weight.grad.abs().sum()) > 0.0


def test_camera_encoder_rejects_candidate_geometry():
    with pytest.raises(ValueError, match="candidate_geometry"):
        tiny_config("model.scorer.candidate_geometry=true", "model.encoder.kind=camera")


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_inference_path_matches_the_plain_forward(precision):
    # bf16 with 1,024 candidates: a reduced-precision pass, the shortlist rescored in fp32
    cfg = tiny_config("model.scorer.candidate_geometry=true", "model.scorer.num_candidates=1024",
                      f"model.scorer.precision={precision}", "model.scorer.rescore_top=768")
    model = make_model(cfg).eval()
    batch = example_batch(cfg.data, batch_size=2, seed=1)
    with torch.no_grad():
        fast = model(batch).scores
    plain = model(batch).scores.detach()  # gradients on: the plain decoder
    tol = 1e-4 if precision == "fp32" else 5e-2
    torch.testing.assert_close(fast, plain, atol=tol, rtol=tol)
    assert torch.equal(fast.argmax(-1), plain.argmax(-1))


def test_route_search_over_the_gathered_route_lines_matches_the_whole_map():
    from momworld.model.candidate_geometry import _red_route_connector, _route_lines

    cfg = tiny_config().data
    obs = example_observation(cfg, (3,), torch.Generator().manual_seed(5))
    obs.map_attrs[1, :, MapAttrIndex.ON_ROUTE] = 0.0  # a scene without a route
    xy = (torch.randn(3, 200, 2, generator=torch.Generator().manual_seed(6)) * 20.0)
    pts, attrs = obs.map_points, obs.map_attrs
    b, lines, points = pts.shape[:3]
    route = obs.map_mask & (attrs[..., MapAttrIndex.ON_ROUTE] > 0.5)
    whole_ok = route[:, :, None].expand(-1, -1, points).reshape(b, -1)
    red, dist, _ = _red_route_connector(xy, pts, whole_ok, attrs)
    rpts, rok, rattrs = _route_lines(pts, obs.map_mask, attrs)
    assert rpts.shape[1] == int(route.sum(1).max()) < lines
    red2, dist2, _ = _red_route_connector(xy, rpts, rok, rattrs)
    torch.testing.assert_close(dist2, dist)
    assert torch.equal(red2, red) and bool(torch.isinf(dist2[1]).all())
