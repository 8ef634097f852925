"""Progress of long work: a rich bar with an ETA on a terminal, a one-line status every
`every` seconds when the output is a file or a pipe (a CI log, `> demo.log`).

`StageProgress.stage(label)` gives a callback `update(done, total, note="")` that library code
calls (the target cache, the evaluator, training through `step_progress`); the library does not
know how progress is shown.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Callable, Iterator

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                           TimeElapsedColumn, TimeRemainingColumn)

__all__ = ["StageProgress", "cli_console", "format_seconds", "step_progress"]

Update = Callable[..., None]  # update(done: int, total: int | None, note: str = "")


def cli_console(stderr: bool = False) -> Console:
    """A console whose lines are not wrapped at 80 columns when it writes to a file."""
    console = Console(stderr=stderr)
    if not console.is_terminal:
        console.soft_wrap = True
    return console


def format_seconds(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


class _StatusLines:
    """The non-terminal form: 'label: 40/120 samples (33 %), 1 min 02 s, about 2 min 04 s
    left' at most every `every` seconds, and once at the end when a line was printed."""

    def __init__(self, console: Console, label: str, unit: str, every: float,
                 clock: Callable[[], float]) -> None:
        self.console, self.label, self.unit, self.every, self.clock = \
            console, label, unit, every, clock
        self.start = self.last = clock()
        self.printed, self.state, self.shown = False, (0, None, ""), None

    def update(self, done: int, total: int | None, note: str = "") -> None:
        self.state = (done, total, note)
        now = self.clock()
        if now - self.last >= self.every:
            self.last = now
            self._print(now)

    def close(self) -> None:
        done, total, _ = self.state
        if self.printed and total and done < total:
            return  # stopped early (an error): the caller reports it
        if self.printed and self.shown != self.state:
            self._print(self.clock())

    def _print(self, now: float) -> None:
        done, total, note = self.state
        elapsed = now - self.start
        unit = f" {self.unit}" if self.unit else ""
        text = f"{self.label}: {done}"
        if total:
            text += f"/{total}{unit} ({100 * done / total:.0f} %), {format_seconds(elapsed)}"
            if 0 < done < total:
                text += f", about {format_seconds(elapsed * (total - done) / done)} left"
        else:
            text += f"{unit}, {format_seconds(elapsed)}"
        self.console.print(text + (f"; {note}" if note else ""), markup=False, highlight=False)
        self.printed, self.shown = True, self.state


class StageProgress:
    """Progress of the stages of one command on one console."""

    def __init__(self, console: Console, every: float = 30.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.console, self.every, self.clock = console, every, clock

    @contextmanager
    def stage(self, label: str, unit: str = "samples") -> Iterator[Update]:
        if not self.console.is_terminal:
            lines = _StatusLines(self.console, label, unit, self.every, self.clock)
            try:
                yield lines.update
            finally:
                lines.close()
            return
        columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
                   TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                   TextColumn("{task.fields[note]}"))
        with Progress(*columns, console=self.console, transient=True) as bar:
            task = bar.add_task(label, total=None, note="")

            def update(done: int, total: int | None, note: str = "") -> None:
                bar.update(task, completed=done, total=total or None, note=note)

            yield update

    def lightning_callback(self, update: Update):
        """A Lightning callback that reports training steps to a stage's `update`."""
        return step_progress(update)


def step_progress(update: Update, loss_key: str = "train/loss"):
    """A Lightning callback that reports optimiser steps (and the training loss) to `update`
    (Lightning is imported here, not when this module is)."""
    from lightning.pytorch.callbacks import Callback

    class StepProgress(Callback):
        def on_train_batch_end(self, trainer, *args, **kwargs) -> None:
            if not trainer.is_global_zero:
                return
            total = trainer.max_steps if trainer.max_steps and trainer.max_steps > 0 else \
                trainer.max_epochs * max(1, int(trainer.num_training_batches))
            metrics = trainer.callback_metrics
            loss = metrics.get(loss_key, metrics.get(f"{loss_key}_step"))
            note = f"loss {float(loss):.3f}" if loss is not None else ""
            update(int(trainer.global_step), int(total), note)

    return StepProgress()
