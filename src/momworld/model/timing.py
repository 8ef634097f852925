"""Per-component planner latency (encoder, MoLWM, scoring, MoFlow), measured in inference mode
with the scene-independent candidate features cached (as in deployment)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from momworld.data.batch import PlannerInputs
from momworld.model.planner import MomWorld

__all__ = ["PlannerTiming", "time_planner"]


@dataclass(frozen=True)
class PlannerTiming:
    """Median milliseconds per call over `repeats` (a call plans one batch)."""

    encoder_ms: float
    molwm_ms: float
    scoring_ms: float
    moflow_ms: float

    @property
    def total_ms(self) -> float:
        return self.encoder_ms + self.molwm_ms + self.scoring_ms + self.moflow_ms


def _ms(fn, sync) -> tuple[float, object]:
    sync()
    start = time.perf_counter()
    out = fn()
    sync()
    return (time.perf_counter() - start) * 1e3, out


@torch.inference_mode()
def time_planner(model: MomWorld, inputs: PlannerInputs, repeats: int = 5,
                 warmup: int = 1) -> PlannerTiming:
    model.eval()
    cuda = inputs.history_valid.is_cuda
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    rows = []
    for i in range(warmup + repeats):
        t_enc, (q, prev) = _ms(lambda: (model.encode(inputs.current),
                                        model.encode(inputs.history)), sync)
        t_world, (rollout, memory) = _ms(lambda: model.imagine(q, prev, inputs.history_valid),
                                         sync)
        t_score, score = _ms(lambda: model.score(q, memory, inputs.current), sync)
        base = model.vocab[score.best]
        t_flow, _ = _ms(lambda: model.refine(base, model.flow_context(rollout, memory)), sync)
        if i >= warmup:
            rows.append((t_enc, t_world, t_score, t_flow))
    med = torch.tensor(rows).median(dim=0).values.tolist()
    return PlannerTiming(*med)
