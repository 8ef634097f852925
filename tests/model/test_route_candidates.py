"""Route-following candidates (`model.scorer.route_candidates`): analytic cases and the model
path."""

import math

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.data.batch import EgoStatusIndex, MapAttrIndex
from momworld.model.example_inputs import example_batch, example_observation
from momworld.model.route_candidates import (ACCEL, BLEND, CURVE_DECEL, DECEL, LAT_ACCEL,
                                             SPEED_SHARES, curve_speed, route_candidates,
                                             route_path)

INTERVAL = 0.5
STEPS = 12  # 6 s


def _obs(lines, speed=0.0, on_route=None, limits=None, connector=None, points=20):
    """An observation (1,) whose first polylines are `lines` (callables s -> (P, 2) points for
    s in [0, 1]), the ego driving +x at `speed`."""
    cfg = tiny_config(f"data.points_per_polyline={points}").data
    obs = example_observation(cfg, (1,), torch.Generator().manual_seed(0))
    obs.map_mask[:] = False
    obs.map_attrs[:] = 0.0
    obs.agent_mask[:] = False
    obs.ego_status[:] = 0.0
    obs.ego_status[0, EgoStatusIndex.VX] = speed
    s = torch.linspace(0.0, 1.0, points)
    for i, line in enumerate(lines):
        obs.map_points[0, i] = line(s)
        obs.map_mask[0, i] = True
        obs.map_attrs[0, i, MapAttrIndex.ON_ROUTE] = 1.0 if on_route is None else on_route[i]
        obs.map_attrs[0, i, MapAttrIndex.SPEED_LIMIT] = 15.0 if limits is None else limits[i]
        obs.map_attrs[0, i, MapAttrIndex.IS_CONNECTOR] = float(bool(connector and connector[i]))
        obs.map_attrs[0, i, MapAttrIndex.WIDTH] = 3.5
    return obs


def _segment(a, b):
    a, b = torch.tensor(a), torch.tensor(b)
    return lambda s: a + s[:, None] * (b - a)


def _arc(centre, radius, start, end):
    """Points on a circle from angle `start` to `end` (radians)."""
    c = torch.tensor(centre)
    return lambda s: c + radius * torch.stack([torch.cos(start + s * (end - start)),
                                               torch.sin(start + s * (end - start))], -1)


def _speeds(c):
    """(K, T) speed between consecutive waypoints (the first from the origin)."""
    xy = torch.cat([torch.zeros_like(c[:, :1, :2]), c[:, :, :2]], 1)
    return (xy[:, 1:] - xy[:, :-1]).norm(dim=-1) / INTERVAL


def test_a_straight_route_at_every_speed_share():
    obs = _obs([_segment((-20.0, 0.0), (120.0, 0.0))], speed=6.0, limits=[10.0])
    c, valid = route_candidates(obs, STEPS, INTERVAL)
    assert c.shape == (1, len(SPEED_SHARES), STEPS, 3) and bool(valid.all())
    c = c[0]
    torch.testing.assert_close(c[..., 1:], torch.zeros(len(SPEED_SHARES), STEPS, 2), atol=1e-5,
                               rtol=0)
    # share 0 stops after v^2 / (2 DECEL) metres and stays; share 1 reaches the 10 m/s limit
    torch.testing.assert_close(c[0, -1, 0], torch.tensor(6.0 ** 2 / (2 * DECEL)), atol=0.05,
                               rtol=0)
    speed = _speeds(c)
    assert float(speed[0, -4:].max()) < 1e-4
    assert abs(float(speed[-1, -1]) - 10.0) < 1e-3
    # (10 - 6) / ACCEL s to reach it: the distance covered by 6 s
    t_up = 4.0 / ACCEL
    want = 6.0 * t_up + 0.5 * ACCEL * t_up ** 2 + 10.0 * (6.0 - t_up)
    assert abs(float(c[-1, -1, 0]) - want) < 0.1
    # the shares in between end at their own speeds, monotone
    ends = speed[:, -1]
    torch.testing.assert_close(ends, torch.tensor(SPEED_SHARES) * 10.0, atol=1e-3, rtol=0)


def test_the_ego_beside_the_lane_blends_in_without_a_jump():
    obs = _obs([_segment((-20.0, 1.5), (120.0, 1.5))], speed=8.0)
    c = route_candidates(obs, STEPS, INTERVAL)[0][0]
    y = c[..., 1]
    assert float(y[:, 0].max()) < 0.2  # 4 m in: the smoothstep has moved 7 % of the way
    done = c[..., 0] >= BLEND * 8.0 + 1e-3  # past the blend's 24 m
    assert bool(done[1:, -1].all())
    torch.testing.assert_close(y[done], torch.full_like(y[done], 1.5), atol=1e-5, rtol=0)
    # headings follow the motion: turning left towards the lane, then straight
    assert float(c[-1, 1, 2]) > 0.0
    torch.testing.assert_close(c[1:, -1, 2], torch.zeros(len(SPEED_SHARES) - 1), atol=1e-4,
                               rtol=0)


def test_standing_still_stays_put_facing_ahead():
    obs = _obs([_segment((-20.0, 0.8), (120.0, 0.8))], speed=0.0)
    c = route_candidates(obs, STEPS, INTERVAL)[0][0]
    torch.testing.assert_close(c[0], torch.zeros(STEPS, 3), atol=1e-6, rtol=0)


def test_a_left_turn_follows_the_connector_and_slows_for_it():
    # lane along +x to (30, 0), a 90 deg left connector of radius 8 (limit 5), lane up +y;
    # from 10 m/s the profiles can slow to the connector's speed at CURVE_DECEL before it
    lines = [_segment((-30.0, 0.0), (30.0, 0.0)),
             _arc((30.0, 8.0), 8.0, -math.pi / 2, 0.0),
             _segment((38.0, 8.0), (38.0, 120.0))]
    obs = _obs(lines, speed=10.0, limits=[14.0, 5.0, 14.0], connector=[False, True, False],
               points=40)
    c = route_candidates(obs, STEPS, INTERVAL)[0][0]
    path, limit = route_path(obs.map_points[0].double(), obs.map_attrs[0].double(),
                             obs.map_mask[0])
    assert float(path[0].norm()) < 1e-6 and float(path[-1, 1]) > 100.0
    # the lanes keep their 14 m/s; inside the connector its own 5 m/s, lowered by the
    # curvature cap of a radius of 8 m: sqrt(LAT_ACCEL x 8) = 4.9 m/s
    curve = math.sqrt(LAT_ACCEL * 8.0)
    assert float(limit[0]) == 14.0 and float(limit[-1]) == 14.0
    inner = (path[:, 0] > 30.5) & (path[:, 1] < 7.5)
    torch.testing.assert_close(limit[inner], torch.full_like(limit[inner], curve), atol=0.01,
                               rtol=0)
    # every waypoint of every profile on the chained centre line (chords of a 40-point arc)
    dense = torch.cat([lines[0](torch.linspace(0, 1, 4000)), lines[1](torch.linspace(0, 1, 4000)),
                       lines[2](torch.linspace(0, 1, 12000))])
    gap = torch.cdist(c[..., :2].reshape(-1, 2).double(), dense.double()).min(dim=1).values
    assert float(gap.max()) < 0.05
    # inside the connector no profile is faster than its limit allows (+ the integration's
    # and the waypoint spacing's slack)
    inside = ((c[..., 0] > 30.5) & (c[..., 1] < 7.5))
    assert bool(inside.any())
    assert float(_speeds(c)[inside].max()) < curve + CURVE_DECEL * INTERVAL + 0.5
    # in the turn the heading is the arc's tangent (the 0.1 s chord's: half a step behind)
    xy = c[..., :2][inside]
    tangent = torch.atan2(xy[:, 1] - 8.0, xy[:, 0] - 30.0) + math.pi / 2
    torch.testing.assert_close(c[..., 2][inside], tangent, atol=0.05, rtol=0)


def test_curve_speed_on_a_circle_and_a_line():
    a = torch.linspace(0.0, math.pi, 30, dtype=torch.float64)
    for radius in (4.6, 20.0):
        circle = radius * torch.stack([torch.cos(a), torch.sin(a)], -1)
        v = curve_speed(circle)
        assert math.isinf(float(v[0])) and math.isinf(float(v[-1]))
        # the chord-based curvature is within 0.1 % of 1 / radius at 30 points
        torch.testing.assert_close(v[1:-1], torch.full((28,), math.sqrt(LAT_ACCEL * radius),
                                                       dtype=v.dtype), rtol=2e-3, atol=0)
    line = torch.stack([torch.linspace(0, 50, 10), torch.zeros(10)], -1)
    assert float(curve_speed(line).min()) > 1e3  # (the curvature clamped at 1e-9)


def test_only_the_route_counts_and_no_route_gives_invalid_rows():
    near = _segment((-20.0, -0.5), (120.0, -0.5))  # nearer, not on the route
    route = _segment((-20.0, 3.0), (120.0, 3.0))
    obs = _obs([near, route], speed=8.0, on_route=[0.0, 1.0])
    c, valid = route_candidates(obs, STEPS, INTERVAL)
    assert bool(valid.all())
    torch.testing.assert_close(c[0, 1:, -1, 1], torch.full((len(SPEED_SHARES) - 1,), 3.0),
                               atol=1e-4, rtol=0)
    obs = _obs([near], speed=8.0, on_route=[0.0])
    c, valid = route_candidates(obs, STEPS, INTERVAL)
    assert not bool(valid.any()) and float(c.abs().sum()) == 0.0


def test_a_polyline_behind_the_ego_is_not_where_the_path_starts():
    # the route's lane behind the ego runs the other way (an earlier pass, say): the path
    # starts on the one running forward
    back = _segment((40.0, 0.2), (-20.0, 0.2))
    ahead = _segment((-20.0, 2.0), (120.0, 2.0))
    obs = _obs([back, ahead], speed=5.0)
    c = route_candidates(obs, STEPS, INTERVAL)[0][0]
    assert float(c[-1, -1, 0]) > 20.0
    torch.testing.assert_close(c[1:, -1, 1], torch.full((len(SPEED_SHARES) - 1,), 2.0),
                               atol=1e-4, rtol=0)


def test_the_interval_must_be_a_multiple_of_the_step():
    obs = _obs([_segment((-20.0, 0.0), (120.0, 0.0))])
    with pytest.raises(ValueError, match="multiple"):
        route_candidates(obs, STEPS, 0.25)


def _model_inputs(cfg, seed=0):
    batch = example_batch(cfg.data, batch_size=2, seed=seed)
    cur = batch.inputs.current
    # scene 0 gets a straight route ahead; scene 1 none (its candidates invalid)
    cur.map_mask[:] = False
    cur.map_attrs[..., MapAttrIndex.ON_ROUTE] = 0.0
    p = cur.map_points.shape[-2]
    s = torch.linspace(-10.0, 60.0, p)
    cur.map_points[0, 0] = torch.stack([s, torch.zeros_like(s)], -1)
    cur.map_mask[0, 0] = True
    cur.map_attrs[0, 0, MapAttrIndex.ON_ROUTE] = 1.0
    cur.map_attrs[0, 0, MapAttrIndex.SPEED_LIMIT] = 10.0
    cur.map_mask[1, 1] = True  # scene 1: one lane, off the route
    return batch


@pytest.mark.parametrize("geometry", [False, True])
def test_model_scores_them_beside_the_vocabulary(geometry):
    extra = ["model.scorer.candidate_geometry=true"] if geometry else []
    cfg = tiny_config(*extra, "model.scorer.route_candidates=true")
    model = make_model(cfg).eval()
    plain = make_model(tiny_config(*extra)).eval()
    plain.load_state_dict(model.state_dict())
    batch = _model_inputs(cfg)
    with torch.no_grad():
        out, ref = model(batch), plain(batch)
    n, k = cfg.model.scorer.num_candidates, len(SPEED_SHARES)
    score = out.score
    assert score.scores.shape == (2, n + k) and ref.score.scores.shape == (2, n)
    # the vocabulary's ranking is unchanged (pi_imi's normaliser shifts every row alike)
    assert torch.equal(score.best, ref.score.best)
    diff = score.scores[:, :n] - ref.score.scores
    torch.testing.assert_close(diff - diff[:, :1], torch.zeros_like(diff), atol=1e-3, rtol=0)
    # scene 1 has no route: its extra rows can never be chosen
    assert bool(torch.isinf(score.scores[1, n:]).all()) and not bool(score.from_extra[1])
    # the plan is the best of all rows
    best_all = score.scores.argmax(-1)
    assert score.from_extra.tolist() == (best_all >= n).tolist()
    for i in range(2):
        if bool(score.from_extra[i]):
            cands, _ = route_candidates(batch.inputs.current, cfg.data.num_waypoints,
                                        cfg.data.waypoint_interval)
            torch.testing.assert_close(out.base_plan[i], cands[i, int(best_all[i]) - n])
        else:
            torch.testing.assert_close(out.base_plan[i], model.vocab[score.best[i]])
    model.train()  # training: the vocabulary alone (the extra rows are inference only)
    assert model(batch).score.scores.shape[1] == round(n * cfg.model.scorer.vocab_keep)


def test_the_vector_preset_has_them_and_a_camera_encoder_refuses_them():
    from momworld.config import preset_config

    assert preset_config("sumo-6s").model.scorer.route_candidates
    assert not preset_config("sumo-6s-camera").model.scorer.route_candidates
    with pytest.raises(ValueError, match="route_candidates"):
        tiny_config("model.scorer.route_candidates=true", "model.encoder.kind=camera")


def test_the_setting_is_an_inference_key():
    from momworld.model.io import INFERENCE_KEYS, inference_config

    assert "model.scorer.route_candidates" in INFERENCE_KEYS
    cfg = inference_config(tiny_config(), ["model.scorer.route_candidates=true"])
    assert cfg.model.scorer.route_candidates


def test_an_extra_row_scores_as_the_same_vocabulary_row_and_can_win():
    from momworld.model.encoder import ego_status_features

    cfg = tiny_config()
    model = make_model(cfg).eval()
    obs = example_batch(cfg.data, batch_size=2, seed=3).inputs.current
    n = cfg.model.scorer.num_candidates
    with torch.no_grad():
        context = model.encoder(obs)
        status = ego_status_features(obs)
        index = torch.arange(n)
        rows = torch.tensor([3, 7])
        extra = (model.vocab[rows][None].expand(2, -1, -1, -1), torch.ones(2, 2, dtype=bool),
                 None)
        ref = model.scorer(model.vocab, context, status, index)
        out = model.scorer(model.vocab, context, status, index, None, None, extra)
        # a copy of a vocabulary row gets that row's logits (it attends to the same summary)
        torch.testing.assert_close(out.imitation_logits[:, n:], ref.imitation_logits[:, rows])
        torch.testing.assert_close(out.subscore_logits[:, n:], ref.subscore_logits[:, rows])
        assert not bool(out.from_extra.any())  # a tie keeps the vocabulary row
        # the vocabulary's rows pushed down: an extra row is the plan
        low = model.scorer(model.vocab, context, status, index, torch.full((n,), -1e3), None,
                           extra)
    assert bool(low.from_extra.all())
    pick = rows[low.scores[:, n:].argmax(-1)]
    torch.testing.assert_close(low.chosen, model.vocab[pick])
    assert torch.equal(low.best, ref.best)  # best stays the best vocabulary row


def test_the_imitation_target_over_extra_rows():
    from momworld.model.scorer import imitation_target

    gen = torch.Generator().manual_seed(0)
    vocab = torch.randn(16, STEPS, 3, generator=gen) * 5.0
    expert = torch.randn(2, STEPS, 3, generator=gen) * 5.0
    extra = torch.stack([expert, expert + 30.0], dim=1)  # (2, 2, T, 3): the expert, far off
    valid = torch.tensor([[True, True], [False, True]])
    plain = imitation_target(vocab, expert, 0.5, 1)
    both = imitation_target(vocab, expert, 0.5, 1, extra, valid)
    assert plain.shape == (2, 16) and both.shape == (2, 18)
    torch.testing.assert_close(both.sum(-1), torch.ones(2))
    assert float(both[0, 16]) > 0.99  # the expert's own future takes the share
    assert float(both[1, 16]) == 0.0  # an invalid row takes none
    # the vocabulary alone keeps its relative shares
    torch.testing.assert_close(both[1, :16] / both[1, :16].sum(), plain[1], atol=1e-6, rtol=0)


def test_route_imitation_trains_on_the_extra_rows():
    with pytest.raises(ValueError, match="route_candidates=true"):
        tiny_config("model.scorer.route_imitation=true")
    cfg = tiny_config("model.scorer.route_candidates=true", "model.scorer.route_imitation=true",
                      "model.scorer.candidate_geometry=true")
    from momworld.model.io import INFERENCE_KEYS

    model = make_model(cfg).train()
    plain = make_model(tiny_config("model.scorer.route_candidates=true",
                                   "model.scorer.candidate_geometry=true")).train()
    plain.load_state_dict(model.state_dict())
    batch = _model_inputs(cfg)
    torch.manual_seed(0)  # the same vocabulary dropout for both
    out = model(batch)
    torch.manual_seed(0)
    ref = plain(batch)
    n = round(cfg.model.scorer.num_candidates * cfg.model.scorer.vocab_keep)
    assert out.score.scores.shape == (2, n + len(SPEED_SHARES))
    assert ref.score.scores.shape == (2, n)  # route_candidates alone: inference only
    total, terms = model.loss(batch, out)
    _, ref_terms = plain.loss(batch, ref)
    assert torch.isfinite(total)
    total.backward()
    # the imitation term now covers scene 0's route rows; the BCE terms are the vocabulary's
    assert float(terms["imitation"]) != float(ref_terms["imitation"])
    for key in ref_terms:
        if key.startswith("bce_"):
            torch.testing.assert_close(terms[key], ref_terms[key])
    assert "model.scorer.route_imitation" not in INFERENCE_KEYS  # it changes what is learnt


def _junction(route_from_left: bool):
    """Two lanes along +x to a junction at x = 40 (right y = 0, left y = 3.2), a left-turn
    connector from one of them up to the next edge's lane (x = 51.2, +y); the straight
    connectors are off the route."""
    turn_y = 3.2 if route_from_left else 0.0
    radius = 11.2
    lines = [_segment((-30.0, 0.0), (40.0, 0.0)), _segment((-30.0, 3.2), (40.0, 3.2)),
             _arc((40.0, turn_y + radius), radius, -math.pi / 2, 0.0)]
    lines.append(_segment((40.0 + radius, turn_y + radius), (40.0 + radius, 100.0)))
    lines.append(_segment((40.0, 0.0), (90.0, 0.0)))  # straight on: not the route
    return lines, [1.0, 1.0, 1.0, 1.0, 0.0], [False, False, True, False, True]


def test_a_lane_of_the_route_that_does_not_turn_hands_the_path_to_the_lane_that_does():
    # the ego in the right lane, the route turning left from the left lane only: the path
    # starts on the left lane (its candidates change lanes), and never on the straight-on one
    lines, on_route, connector = _junction(route_from_left=True)
    obs = _obs(lines, speed=8.0, on_route=on_route, connector=connector, points=40)
    path, _ = route_path(obs.map_points[0].double(), obs.map_attrs[0].double(), obs.map_mask[0],
                         lane_change=True)
    torch.testing.assert_close(path[0], torch.tensor([0.0, 3.2], dtype=path.dtype), atol=1e-6,
                               rtol=0)
    assert float(path[-1, 1]) > 90.0  # through the turn to the next edge
    c = route_candidates(obs, STEPS, INTERVAL, lane_change=True)[0][0]
    # the moving profiles' first waypoint starts sideways smoothly, the fastest is in the
    # left lane before the junction
    assert float(c[1:, 0, 1].abs().max()) < 0.5
    before = c[-1, :, 0] < 38.0
    assert bool(before.any()) and abs(float(c[-1][before][-1, 1]) - 3.2) < 0.3
    # lateral blend over at least BLEND_SLOPE metres per metre of offset
    first = c[-1, c[-1, :, 1] > 3.1][0]
    assert float(first[0]) >= 4.0 * 3.2 - 1.0


def test_the_lane_the_ego_is_in_keeps_the_path_where_it_turns_itself():
    lines, on_route, connector = _junction(route_from_left=False)
    obs = _obs(lines, speed=8.0, on_route=on_route, connector=connector, points=40)
    path, _ = route_path(obs.map_points[0].double(), obs.map_attrs[0].double(), obs.map_mask[0],
                         lane_change=True)
    assert float(path[0].norm()) < 1e-6 and float(path[-1, 1]) > 90.0


def test_at_the_destination_the_path_stays_in_the_ego_lane():
    # both lanes end inside the map (the route's last edge): no lane change
    lines = [_segment((-30.0, 0.0), (40.0, 0.0)), _segment((-30.0, 3.2), (40.0, 3.2)),
             _segment((-30.0, -40.0), (-30.0, 60.0))]  # a far road setting the map's radius
    obs = _obs(lines, speed=8.0, on_route=[1.0, 1.0, 0.0])
    path, _ = route_path(obs.map_points[0].double(), obs.map_attrs[0].double(), obs.map_mask[0],
                         lane_change=True)
    assert float(path[0].norm()) < 1e-6


def test_a_lane_whose_connector_is_seen_goes_on_even_if_the_next_lane_is_not():
    # the observation's polyline cap can leave out the lane after the connector: the right
    # lane's chain still goes on through its connector, the ego's lane ends at the junction
    radius = 11.2
    lines = [_segment((-30.0, 0.0), (40.0, 0.0)), _segment((-30.0, -3.2), (40.0, -3.2)),
             _arc((40.0, -3.2 - radius), radius, math.pi / 2, 0.0),
             _segment((-30.0, -40.0), (-30.0, 60.0))]  # a far road setting the map's radius
    obs = _obs(lines, speed=8.0, on_route=[1.0, 1.0, 1.0, 0.0],
               connector=[False, False, True, False], points=40)
    path, _ = route_path(obs.map_points[0].double(), obs.map_attrs[0].double(), obs.map_mask[0],
                         lane_change=True)
    torch.testing.assert_close(path[0], torch.tensor([0.0, -3.2], dtype=path.dtype), atol=1e-6,
                               rtol=0)


def test_no_lane_change_without_room_before_the_junction():
    # 20 m before the junction at 8 m/s the blend (24 m) would end inside it: the path stays
    # on the ego's lane
    lines, on_route, connector = _junction(route_from_left=True)
    obs = _obs(lines, speed=8.0, on_route=on_route, connector=connector, points=40)
    obs.map_points[0, :, :, 0] -= 20.0  # the junction 20 m ahead instead of 40
    path, _ = route_path(obs.map_points[0].double(), obs.map_attrs[0].double(), obs.map_mask[0],
                         speed=8.0, lane_change=True)
    assert float(path[0].norm()) < 1e-6
    # standing 25 m before it, the change (over 4 m per metre of offset, 12.8 m, + 10 m) fits
    obs.map_points[0, :, :, 0] += 5.0
    path, _ = route_path(obs.map_points[0].double(), obs.map_attrs[0].double(), obs.map_mask[0],
                         speed=0.0, lane_change=True)
    torch.testing.assert_close(path[0], torch.tensor([0.0, 3.2], dtype=path.dtype), atol=1e-6,
                               rtol=0)


def test_lane_changes_are_an_inference_setting_off_by_default():
    from momworld.config import preset_config
    from momworld.model.io import INFERENCE_KEYS, inference_config

    # off: the path stays on the nearest lane, as the candidates always did
    lines, on_route, connector = _junction(route_from_left=True)
    obs = _obs(lines, speed=8.0, on_route=on_route, connector=connector, points=40)
    path, _ = route_path(obs.map_points[0].double(), obs.map_attrs[0].double(), obs.map_mask[0],
                         speed=8.0)
    assert float(path[0].norm()) < 1e-6
    assert not preset_config("sumo-6s").model.scorer.route_lane_change
    assert "model.scorer.route_lane_change" in INFERENCE_KEYS
    cfg = inference_config(preset_config("sumo-6s"), ["model.scorer.route_lane_change=true"])
    assert cfg.model.scorer.route_lane_change
    with pytest.raises(ValueError, match="route_candidates=true too"):
        tiny_config("model.scorer.route_lane_change=true")


@pytest.mark.parametrize("lane_change", [False, True])
def test_the_model_builds_them_with_its_lane_change_setting(lane_change, monkeypatch):
    import momworld.model.planner as planner

    seen = []

    def spy(obs, num_waypoints, interval, lane_change=False):
        seen.append(lane_change)
        return route_candidates(obs, num_waypoints, interval, lane_change)

    monkeypatch.setattr(planner, "route_candidates", spy)
    cfg = tiny_config("model.scorer.route_candidates=true",
                      f"model.scorer.route_lane_change={str(lane_change).lower()}")
    with torch.no_grad():
        make_model(cfg).eval()(_model_inputs(cfg))
    assert seen == [lane_change]
