"""The demo's robustness section on a small data folder: one table (clean and each corruption
setting, every planner) and the degradation plot, appended to report.md."""

from __future__ import annotations

from momworld.config import preset_config
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.io import save_model
from momworld.model.planner import MomWorld
from momworld.training import demo_robustness
from momworld.training.demo_robustness import SETTINGS, robustness_section


def test_the_section_tables_every_setting_and_draws_the_curves(data_dir, tmp_path, monkeypatch):
    cfg = preset_config("tiny")
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed=1)
    runs = {}
    for name, folder in (("MomWorld", "momworld"), ("Base planner", "base")):
        runs[name] = tmp_path / "runs" / folder
        save_model(MomWorld(cfg, vocab), runs[name] / "checkpoints" / "last.safetensors")
    (tmp_path / "report.md").write_text("# report\n")
    monkeypatch.setitem(demo_robustness.SAMPLES, "quick", 6)
    lines = []
    text = robustness_section(tmp_path, data_dir, runs, "quick", lines.append)
    report = (tmp_path / "report.md").read_text()
    assert report.startswith("# report\n") and report.endswith(text)
    assert "## Robustness" in text and "6 samples" in text
    for setting in ("clean", *SETTINGS):
        for planner in ("MomWorld", "Base planner", "Constant velocity"):
            assert f"| {setting} | {planner} |" in text, (setting, planner)
    assert (tmp_path / "figures" / "degradation.png").is_file()
    assert "figures/degradation.png" in text and lines
