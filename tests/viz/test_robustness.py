"""Degradation sweep: corruptions reach the planner's inputs only, and the table and curves show
every setting."""

from __future__ import annotations

import numpy as np

from momworld.data.config import DataConfig
from momworld.data.corruptions import parse_corruptions
from momworld.data.dataset import MomWorldDataset
from momworld.training.baselines import ConstantVelocityPlanner
from momworld.training.robustness import evaluate_robustness
from momworld.viz.robustness import degradation_curves, degradation_markdown, plot_degradation


class NearestAgentPlanner:
    """Drives 1 m/s toward the nearest visible agent: a planner that reads the agents."""

    name = "Nearest agent"

    def __init__(self, config: DataConfig) -> None:
        self.times = config.waypoint_interval * np.arange(1, config.num_waypoints + 1)

    def plan(self, batch) -> np.ndarray:
        agents = batch.inputs.current.agents.double().numpy()[:, 0, :2]  # (B, 2)
        direction = agents / np.maximum(np.linalg.norm(agents, axis=1, keepdims=True), 1e-6)
        xy = direction[:, None, :] * self.times[None, :, None]
        return np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], -1)


def test_sweep_table_and_curves(data_dir, tmp_path):
    cfg = DataConfig()
    dataset = MomWorldDataset(data_dir, cfg, "val")
    planners = [ConstantVelocityPlanner(cfg), NearestAgentPlanner(cfg)]
    settings = [parse_corruptions(s) for s in
                ("agent_dropout:0.5", "agent_dropout:1", "frozen_frame:1")]
    result = evaluate_robustness(planners, dataset, settings, seed=3, pdm=False, workers=1)
    assert result.settings == ["clean", "agent_dropout:0.5", "agent_dropout:1", "frozen_frame:1"]
    cv = {s: result.metrics[s]["Constant velocity"]["l2"].mean for s in result.settings}
    near = {s: result.metrics[s]["Nearest agent"]["l2"].mean for s in result.settings}
    # hiding agents leaves a planner that never reads them, and the targets, exactly as they were
    assert cv["agent_dropout:1"] == cv["clean"]
    assert near["agent_dropout:1"] != near["clean"]
    assert near["frozen_frame:1"] != near["clean"]  # the agents of the earlier frame
    e = result.metrics["clean"]["Nearest agent"]["l2"]
    assert e.lo <= e.mean <= e.hi and e.n == len(dataset)
    md = degradation_markdown(result)
    assert md.count("| agent_dropout:0.5 |") == 2 and "seed 3" in md
    assert [lv for lv, _ in degradation_curves(result)["agent_dropout"]] == [0.0, 0.5, 1.0]
    png = plot_degradation(result, tmp_path / "deg.png")
    assert png.exists() and png.stat().st_size > 1000
    assert result.to_dict()["metrics"]["clean"]["Nearest agent"]["l2"]["n"] == len(dataset)


def test_method_metrics_epdms_and_collision(data_dir):
    from dataclasses import replace

    from momworld.training.evaluate import evaluate_planners
    from momworld.training.robustness import method_metrics

    cfg = DataConfig()
    dataset = MomWorldDataset(data_dir, cfg, "val")
    m = evaluate_planners([ConstantVelocityPlanner(cfg)], dataset, pdm=False, workers=1).methods[0]
    n = len(dataset)
    epdms = np.linspace(0.0, 1.0, n)
    out = method_metrics(replace(m, pdm_v2={"epdms": epdms}), samples=200, seed=1)
    assert abs(out["epdms"].mean - 100 * epdms.mean()) < 1e-9
    assert out["epdms"].lo < out["epdms"].mean < out["epdms"].hi
    hit = m.open_loop.collided.any(1)[m.open_loop.valid]
    assert abs(out["collision"].mean - 100 * hit.mean()) < 1e-9
    assert "epdms" not in method_metrics(m)
