"""`momworld eval --ablations` on a tiny budget: rows train, evaluate and print in the layout of
the paper's tables."""

from __future__ import annotations

from momworld.config import ablation_rows
from momworld.training.ablations import COMPONENTS, run_ablations
from train_helpers import make_data_folder, write_vocab


def test_ablation_rows_train_and_print(tmp_path):
    data = make_data_folder(tmp_path / "data")
    vocab = write_vocab(data / "vocab.npy")
    names = ("base", "+FWM", "no reset gate (g=0)")
    md = run_ablations(data, tmp_path / "abl", preset="tiny", vocab=vocab, max_steps=2,
                       tables=("component", "molwm"), names=names,
                       overrides=("train.num_workers=0",))
    assert "### Ablation: component" in md and "### Ablation: molwm" in md
    assert all(c in md for c in COMPONENTS)
    assert "no reset gate (g=0)" in md
    lines = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert len(lines) == 2 + 3  # two headers, three rows
    assert (tmp_path / "abl" / "ablations.json").is_file()
    assert {r.name for r in ablation_rows()} >= set(names)
