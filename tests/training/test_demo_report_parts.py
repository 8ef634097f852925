"""The demo report scores the last checkpoint (not the best-validation one, chosen on the
evaluation's own networks), and captions every figure it draws."""

from __future__ import annotations

import json
from pathlib import Path

from momworld.training import demo_report


def test_report_scores_the_last_checkpoint(tmp_path: Path):
    folder = tmp_path / "run" / "checkpoints"
    folder.mkdir(parents=True)
    for name, step in (("best", 120), ("last", 500)):
        (folder / f"{name}.safetensors").write_bytes(b"")
        (folder / f"{name}.meta.json").write_text(json.dumps({"global_step": step}))
    path, step = demo_report._last_checkpoint(tmp_path / "run")
    assert path.name == "last.safetensors" and step == 500


def test_every_figure_has_a_caption():
    import numpy as np
    from types import SimpleNamespace

    plans = np.zeros((3, 6, 3))
    method = SimpleNamespace(plans=plans)
    result = SimpleNamespace(method=lambda name: method)
    figs = {k: Path(f"{k}.png") for k in ("candidates_braking", "candidates_turning", "gates",
                                          "consecutive", "training_curves")}
    captions = demo_report._captions(figs, result, gate=0.25)
    assert set(figs) <= set(captions)
    assert "sigma(b) = 0.250" in captions["gates"]
    assert "braking" in captions["candidates_braking"]
