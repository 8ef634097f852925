"""The counterfactual sensitivity set: each variant changes the planner's inputs as stated; a
scripted planner that reads the speed limit, the leader and the lights passes, a constant
velocity planner fails; `momworld eval --counterfactual` writes the table."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from torch.utils.data import DataLoader

from momworld.config import preset_config
from momworld.data.batch import MapAttrIndex
from momworld.data.collate import collate
from momworld.data.corruptions import _arrays
from momworld.data.dataset import MomWorldDataset
from momworld.data.schema import AgentIndex
from momworld.training.baselines import ConstantVelocityPlanner
from momworld.training.counterfactual import (LEADER_GAP, LIMIT_FACTOR, VARIANTS,
                                              apply_variant, counterfactual_markdown,
                                              evaluate_counterfactuals, variant_inputs)
from scene_factories import synthetic_scene, write_data_folder


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """Two 20 s straight-road scenes: the ego reaches the junction connector at 150 m."""
    scenes = [synthetic_scene(n, k, num_steps=200, num_agents=8)
              for k, n in enumerate(("net-a", "net-b"))]
    return write_data_folder(tmp_path_factory.mktemp("cf-data"), scenes)


@pytest.fixture(scope="module")
def dataset(data_dir):
    # a polyline budget that keeps the route's junction connector in view
    cfg = preset_config("tiny", ["data.max_polylines=12"]).data
    return MomWorldDataset(data_dir, cfg, "all")


@pytest.fixture(scope="module")
def batch(dataset):
    return next(iter(DataLoader(dataset, batch_size=64, shuffle=False, collate_fn=collate)))


class ScriptedPlanner:
    """Drives straight at 90 % of the route's speed limit, slows to stop 8 m behind a car in
    its lane and 3 m before a red route connector ahead."""

    name = "scripted"

    def __init__(self, config) -> None:
        self.t = config.waypoint_interval * np.arange(1, config.num_waypoints + 1)
        self.horizon = self.t[-1]

    def plan(self, batch) -> np.ndarray:
        cur = batch.inputs.current
        out = np.zeros((batch.batch_size, len(self.t), 3))
        for b in range(batch.batch_size):
            attrs, mask = cur.map_attrs[b].numpy(), cur.map_mask[b].numpy()
            route = mask & (attrs[:, MapAttrIndex.ON_ROUTE] > 0.5)
            v = 0.9 * attrs[route if route.any() else mask, MapAttrIndex.SPEED_LIMIT].max()
            ag, am = cur.agents[b].numpy(), cur.agent_mask[b].numpy()
            lane = am & (ag[:, 0] > 0) & (np.abs(ag[:, 1]) < 1.75) & (ag[:, 0] < 30)
            if lane.any():
                v = min(v, max(0.0, ag[lane, 0].min() - 8.0) / self.horizon)
            pts = cur.map_points[b].numpy()
            red = route & (attrs[:, MapAttrIndex.IS_CONNECTOR] > 0.5) \
                & (attrs[:, MapAttrIndex.LIGHT_RED] > 0.5) & (pts[..., 0] > 0).any(-1)
            if red.any():
                stop = np.where(pts[red][..., 0] > 0, pts[red][..., 0], np.inf).min()
                v = min(v, max(0.0, stop - 3.0) / self.horizon)
            out[b, :, 0] = v * self.t
        return out


def test_variants_change_the_inputs_as_stated(batch, dataset):
    dt = dataset.config.history_interval
    seen = {v: 0 for v in VARIANTS}
    for b in range(batch.batch_size):
        cur, hist = _arrays(batch.inputs.current, b), _arrays(batch.inputs.history, b)
        valid = float(batch.inputs.history_valid[b])
        for variant in VARIANTS:
            c2, h2, info = apply_variant(variant, cur, hist, valid, dt)
            for before, after in ((cur, c2), (hist, h2)):
                np.testing.assert_array_equal(before.ego_status, after.ego_status)
                np.testing.assert_array_equal(before.command, after.command)
            if not info["applicable"]:
                continue
            seen[variant] += 1
            if variant == "speed_limit_40":
                for before, after in ((cur, c2), (hist, h2)):
                    np.testing.assert_allclose(after.map_attrs[:, MapAttrIndex.SPEED_LIMIT],
                                               LIMIT_FACTOR * before.map_attrs[
                                                   :, MapAttrIndex.SPEED_LIMIT])
                    np.testing.assert_array_equal(after.agents, before.agents)
            elif variant == "leader_inserted":
                gap = LEADER_GAP[0] + LEADER_GAP[1] * np.hypot(*cur.ego_status[:2])
                hit = c2.agent_mask & np.isclose(c2.agents[:, AgentIndex.X], gap) \
                    & (c2.agents[:, AgentIndex.Y] == 0) & (c2.agents[:, AgentIndex.VX] == 0)
                assert hit.sum() == 1
                d = np.hypot(c2.agents[c2.agent_mask, 0], c2.agents[c2.agent_mask, 1])
                assert np.all(np.diff(d) >= 0)  # still nearest first
                assert c2.agent_mask.sum() == min(cur.agent_mask.sum() + 1, len(cur.agent_mask))
                rec = np.sort(np.hypot(*cur.agents[cur.agent_mask, :2].T))
                np.testing.assert_allclose(np.sort(d[~np.isclose(d, gap)]), rec[: len(d) - 1])
                np.testing.assert_array_equal(c2.map_attrs, cur.map_attrs)
            elif variant == "leader_removed":
                assert c2.agent_mask.sum() == cur.agent_mask.sum() - 1
                ahead = c2.agent_mask & (c2.agents[:, 0] > 0) & (np.abs(c2.agents[:, 1]) < 1.75)
                lead = cur.agents[cur.agent_mask & (cur.agents[:, 0] > 0)
                                  & (np.abs(cur.agents[:, 1]) < 1.75), 0].min()
                assert not (ahead & np.isclose(c2.agents[:, 0], lead)).any()
            else:
                conn = (c2.map_attrs[:, MapAttrIndex.IS_CONNECTOR] > 0.5) \
                    & (c2.map_attrs[:, MapAttrIndex.ON_ROUTE] > 0.5) & c2.map_mask \
                    & (c2.map_points[..., 0] > 0).any(-1)
                assert conn.any() and (c2.map_attrs[conn, MapAttrIndex.LIGHT_RED] == 1).all()
                assert (c2.map_attrs[conn, MapAttrIndex.LIGHT_GREEN] == 0).all()
                np.testing.assert_array_equal(c2.map_attrs[~conn], cur.map_attrs[~conn])
    assert all(n > 0 for n in seen.values()), seen
    changed, _ = variant_inputs(batch.inputs, "speed_limit_40", dt)  # the batch-level twin
    np.testing.assert_allclose(changed.current.map_attrs[..., MapAttrIndex.SPEED_LIMIT],
                               LIMIT_FACTOR * batch.inputs.current.map_attrs[
                                   ..., MapAttrIndex.SPEED_LIMIT])


def test_a_planner_that_reads_the_scene_passes_and_a_constant_one_fails(dataset):
    result = evaluate_counterfactuals([ScriptedPlanner(dataset.config),
                                       ConstantVelocityPlanner(dataset.config)], dataset)
    scripted, constant = result.rows["scripted"], result.rows["Constant velocity"]
    for variant in VARIANTS:
        assert scripted[variant]["applicable"] > 0
        assert scripted[variant]["expected"] >= 90.0, (variant, scripted[variant])
        assert scripted[variant]["changed"] > 0
        assert constant[variant]["changed"] == 0.0
    assert scripted["speed_limit_40"]["speed_variant"] < scripted["speed_limit_40"]["speed"]
    assert constant["speed_limit_40"]["expected"] < 50.0
    assert constant["leader_inserted"]["expected"] < 50.0
    md = counterfactual_markdown(result)
    assert md.count("| scripted |") == len(VARIANTS)
    with pytest.raises(ValueError, match="unknown counterfactual variant"):
        evaluate_counterfactuals([constant], dataset, variants=("rain",))


def test_eval_counterfactual_cli_writes_the_table(data_dir, tmp_path, capsys):
    from momworld.cli.main import main
    from momworld.model.example_inputs import arc_vocabulary
    from momworld.model.io import save_model
    from momworld.model.planner import MomWorld

    cfg = preset_config("tiny")
    d = cfg.data
    ckpt = tmp_path / "tiny.safetensors"
    save_model(MomWorld(cfg, arc_vocabulary(cfg.model.scorer.num_candidates, d.num_waypoints,
                                            d.waypoint_interval)), ckpt)
    saved, sys.argv = sys.argv, ["momworld", "eval", str(data_dir), "--checkpoint", str(ckpt),
                                 "--out", str(tmp_path / "cf"), "--counterfactual"]
    try:
        main()
    except SystemExit as exc:
        assert not exc.code, capsys.readouterr().err
    finally:
        sys.argv = saved
    summary = json.loads((tmp_path / "cf" / "counterfactual.json").read_text())
    assert set(summary["rows"]) == {"MomWorld", "MomWorld base plan (tau0, no MoFlow)",
                                    "Constant velocity"}
    assert set(summary["rows"]["MomWorld"]) == set(VARIANTS)
    assert "| MomWorld | speed_limit_40 |" in (tmp_path / "cf" / "counterfactual.md").read_text()
