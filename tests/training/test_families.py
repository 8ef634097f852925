"""`momworld eval --by-family` and `--split heldout`: a network family kept out of training
(`data.heldout_kinds`) is evaluated on its own and reported per family."""

from __future__ import annotations

import json
import sys

from momworld.config import preset_config
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.io import save_model
from momworld.model.planner import MomWorld
from momworld.training.families import network_family
from train_helpers import make_data_folder


def _eval(argv, capsys) -> None:
    from momworld.cli.main import main

    saved, sys.argv = sys.argv, ["momworld", "eval", *argv]
    try:
        main()
    except SystemExit as exc:
        assert not exc.code, capsys.readouterr().err
    finally:
        sys.argv = saved


def test_heldout_family_is_evaluated_and_reported_apart(tmp_path, capsys):
    assert network_family("grid-3x3-l2-s17") == "grid"
    data = make_data_folder(tmp_path / "data", ("grid-a", "grid-b", "grid-c", "random-d"))
    cfg = preset_config("tiny", ["data.heldout_kinds=random"])
    d = cfg.data
    ckpt = tmp_path / "tiny.safetensors"
    save_model(MomWorld(cfg, arc_vocabulary(cfg.model.scorer.num_candidates, d.num_waypoints,
                                            d.waypoint_interval)), ckpt)
    _eval([str(data), "-c", str(ckpt), "--out", str(tmp_path / "all"), "--split", "all",
           "--no-pdm", "--by-family"], capsys)
    fam = json.loads((tmp_path / "all" / "results.json").read_text())["families"]
    assert fam["networks"] == {"grid": ["grid-a", "grid-b", "grid-c"], "random": ["random-d"]}
    assert set(fam["metrics"]) == {"grid", "random"}
    assert "### Per network family" in (tmp_path / "all" / "results.md").read_text()
    _eval([str(data), "-c", str(ckpt), "--out", str(tmp_path / "held"), "--split", "heldout",
           "--no-pdm", "--by-family"], capsys)
    held = json.loads((tmp_path / "held" / "results.json").read_text())["families"]
    assert held["networks"] == {"random": ["random-d"]}
    assert held["samples"]["random"] == fam["samples"]["random"]
