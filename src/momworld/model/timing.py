"""Per-component planner latency (encoder, MoLWM, scoring, MoFlow), measured in inference mode
with the scene-independent candidate features cached (as in deployment).

With the camera encoder the encoder splits into the image backbone (every view of the current
and history frames through the ResNet and its projection) and the lifting (ray encodings and
the query decoder), the rows of the paper's latency table. Each part is timed in wall-clock
and in CPU time of this process (all its threads): on a shared machine the wall time depends
on the other load, the CPU time and the shares of it much less.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from momworld.data.batch import PlannerInputs
from momworld.model.planner import MomWorld

__all__ = ["PlannerTiming", "time_planner"]

PARTS = ("backbone", "lifting", "molwm", "scoring", "moflow")


@dataclass(frozen=True)
class PlannerTiming:
    """Median milliseconds per call over `repeats` (a call plans one batch); `cpu_ms` the
    medians of this process's CPU time per part. backbone_ms / lifting_ms are 0 for the
    vector encoder (its whole encoder is `encoder_ms`)."""

    encoder_ms: float
    molwm_ms: float
    scoring_ms: float
    moflow_ms: float
    backbone_ms: float = 0.0
    lifting_ms: float = 0.0
    cpu_ms: dict | None = None

    @property
    def total_ms(self) -> float:
        return self.encoder_ms + self.molwm_ms + self.scoring_ms + self.moflow_ms

    def cpu_shares(self) -> dict[str, float]:
        """Each part's share of the CPU time per call (encoder parts apart where measured)."""
        cpu = self.cpu_ms or {}
        total = sum(cpu.values()) or 1.0
        return {k: v / total for k, v in cpu.items()}


def _ms(fn, sync) -> tuple[float, float, object]:
    sync()
    start, cpu = time.perf_counter(), time.process_time()
    out = fn()
    sync()
    return (time.perf_counter() - start) * 1e3, (time.process_time() - cpu) * 1e3, out


def _encode(model: MomWorld, inputs: PlannerInputs, sync) -> tuple[list, list, tuple]:
    """(wall ms, cpu ms) per encoder part and (Q_t, Q_{t-1})."""
    encoder = model.encoder
    if not hasattr(encoder, "image_features"):  # the vector encoder: one part
        wall, cpu, out = _ms(lambda: (model.encode(inputs.current),
                                      model.encode(inputs.history)), sync)
        return [wall], [cpu], out
    w1, c1, feats = _ms(lambda: (encoder.image_features(inputs.current),
                                 encoder.image_features(inputs.history)), sync)
    w2, c2, out = _ms(lambda: (encoder.lift(inputs.current, feats[0]),
                               encoder.lift(inputs.history, feats[1])), sync)
    return [w1, w2], [c1, c2], out


@torch.inference_mode()
def time_planner(model: MomWorld, inputs: PlannerInputs, repeats: int = 5,
                 warmup: int = 1) -> PlannerTiming:
    model.eval()
    cuda = inputs.history_valid.is_cuda
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    walls, cpus = [], []
    for i in range(warmup + repeats):
        w_enc, c_enc, (q, prev) = _encode(model, inputs, sync)
        w_world, c_world, (rollout, memory) = _ms(
            lambda: model.imagine(q, prev, inputs.history_valid), sync)
        w_score, c_score, score = _ms(lambda: model.score(q, memory, inputs.current), sync)
        base = model.vocab[score.best]
        w_flow, c_flow, _ = _ms(lambda: model.refine(base, model.flow_context(rollout, memory)),
                                sync)
        if i >= warmup:
            walls.append([*w_enc, w_world, w_score, w_flow])
            cpus.append([*c_enc, c_world, c_score, c_flow])
    wall = torch.tensor(walls, dtype=torch.float64).median(dim=0).values.tolist()
    cpu = torch.tensor(cpus, dtype=torch.float64).median(dim=0).values.tolist()
    if len(wall) == 5:  # camera: backbone, lifting, molwm, scoring, moflow
        return PlannerTiming(wall[0] + wall[1], *wall[2:], backbone_ms=wall[0],
                             lifting_ms=wall[1], cpu_ms=dict(zip(PARTS, cpu)))
    return PlannerTiming(*wall, cpu_ms=dict(zip(("encoder", *PARTS[2:]), cpu)))
