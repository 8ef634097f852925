"""Progress of long stages: status lines with an ETA when the output is a file, log lines not
wrapped at 80 columns, Lightning's banner and model summary off in quiet training."""

from __future__ import annotations

import io
import sys
from pathlib import Path

from rich.console import Console

from momworld.cli.progress import StageProgress, cli_console, format_seconds

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _file_console() -> tuple[Console, io.StringIO]:
    buffer = io.StringIO()
    return Console(file=buffer, force_terminal=False, soft_wrap=True), buffer


def test_a_file_gets_a_status_line_every_period_with_an_eta():
    console, buffer = _file_console()
    clock = Clock()
    with StageProgress(console, every=30.0, clock=clock).stage("targets") as update:
        for done in range(0, 121, 10):  # 10 samples every 10 s
            clock.now = done * 1.0
            update(done, 120)
    lines = buffer.getvalue().splitlines()
    assert lines[0] == "targets: 30/120 samples (25 %), 30 s, about 1 min 30 s left"
    assert lines[1] == "targets: 60/120 samples (50 %), 1 min 00 s, about 1 min 00 s left"
    assert lines[-1] == "targets: 120/120 samples (100 %), 2 min 00 s"
    assert len(lines) == 4  # at 30, 60, 90 and 120 s; the closing line is not repeated


def test_the_last_state_is_printed_when_the_stage_ends():
    console, buffer = _file_console()
    clock = Clock()
    with StageProgress(console, every=30.0, clock=clock).stage("targets") as update:
        clock.now = 40.0
        update(40, 100)
        clock.now = 50.0
        update(100, 100)
    assert buffer.getvalue().splitlines()[-1] == "targets: 100/100 samples (100 %), 50 s"


def test_a_short_stage_prints_nothing_and_a_note_is_appended():
    console, buffer = _file_console()
    clock = Clock()
    with StageProgress(console, every=30.0, clock=clock).stage("training", "steps") as update:
        update(5, 40, "loss 2.000")
    assert buffer.getvalue() == ""
    with StageProgress(console, every=30.0, clock=clock).stage("training", "steps") as update:
        clock.now = 31.0
        update(10, 40, "loss 1.500")
    assert "training: 10/40 steps (25 %), 31 s, about 1 min 33 s left; loss 1.500" in \
        buffer.getvalue()


def test_a_stage_without_unit_shows_the_note_of_its_phase():
    console, buffer = _file_console()
    clock = Clock()
    with StageProgress(console, every=10.0, clock=clock).stage("evaluation", "") as update:
        clock.now = 20.0
        update(100, 400, "PDM scoring")
    assert buffer.getvalue().splitlines()[0] == \
        "evaluation: 100/400 (25 %), 20 s, about 1 min 00 s left; PDM scoring"


def test_a_terminal_gets_a_bar_and_no_status_lines():
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=True, width=100)
    clock = Clock()
    with StageProgress(console, every=0.0, clock=clock).stage("targets") as update:
        update(3, 10)
    assert "targets: 3/10" not in buffer.getvalue()  # drawn by the bar, not as lines


def test_log_lines_written_to_a_file_are_not_wrapped(tmp_path, monkeypatch):
    long_line = "word " * 60  # 300 columns
    with open(tmp_path / "log.txt", "w") as file:
        monkeypatch.setattr(sys, "stdout", file)
        cli_console().print(long_line)
    assert (tmp_path / "log.txt").read_text() == long_line + "\n"


def test_format_seconds():
    assert [format_seconds(s) for s in (0.4, 59, 61, 3600 + 120)] == \
        ["0 s", "59 s", "1 min 01 s", "1 h 02 min"]


def test_quiet_training_has_no_banner_tips_or_summary(tmp_path, capfd):
    """A tiny run with `quiet=True` and the status-line callback: Lightning prints nothing."""
    from train_helpers import make_data_folder, write_vocab

    from momworld.cli.progress import step_progress
    from momworld.training.run import TrainRequest, train

    data = make_data_folder(tmp_path / "data")
    vocab = write_vocab(tmp_path / "vocab.npy")
    seen = []
    request = TrainRequest(data=data, out=tmp_path / "run", preset="tiny", vocab=vocab,
                           max_steps=3, accelerator="cpu", progress=False, quiet=True,
                           callbacks=(step_progress(lambda *a: seen.append(a)),))
    capfd.readouterr()
    train(request)
    out, err = capfd.readouterr()
    for noise in ("GPU available", "Tip:", "Trainable params", "Total params"):
        assert noise not in out + err
    assert [s[:2] for s in seen] == [(1, 3), (2, 3), (3, 3)]
    assert seen[-1][2].startswith("loss ")
