"""Reduced precision: which devices have fast bf16 / fp16, and switching a built planner's
inference precision (`model.scorer.precision`) without rebuilding it."""

from __future__ import annotations

import dataclasses

import torch

from momworld.model.config import Precision

__all__ = ["cpu_capability", "cpu_has_fast_bf16", "precision_supported", "with_precision"]


def cpu_has_fast_bf16() -> bool:
    """Whether this CPU multiplies bf16 matrices natively (AMX tiles or AVX-512-BF16);
    without them bf16 is emulated and slower than fp32."""
    cpu = torch.cpu
    amx = getattr(cpu, "_is_amx_tile_supported", lambda: False)()
    avx = getattr(cpu, "_is_avx512_bf16_supported", lambda: False)()
    return bool(amx or avx)


def cpu_capability() -> dict:
    """What this CPU offers torch's kernels: the vector ISA torch dispatches to (e.g. AVX2,
    AVX512), AMX tiles, AVX-512-BF16, and whether bf16 is fast here."""
    cpu = torch.cpu
    return {"isa": torch.backends.cpu.get_cpu_capability(),
            "amx": bool(getattr(cpu, "_is_amx_tile_supported", lambda: False)()),
            "avx512_bf16": bool(getattr(cpu, "_is_avx512_bf16_supported", lambda: False)()),
            "fast_bf16": cpu_has_fast_bf16()}


def precision_supported(precision: Precision | str, device: str | torch.device) -> str | None:
    """None when `precision` runs fast on `device`, else the reason it does not."""
    precision = Precision(precision)
    kind = torch.device(device).type
    if precision == Precision.FP32:
        return None
    if kind == "cuda":
        if precision == Precision.BF16 and not torch.cuda.is_bf16_supported():
            return "this GPU has no bf16 support; use fp16"
        return None
    if precision == Precision.FP16:
        return "fp16 inference is for GPUs; on CPU use bf16 (AMX / AVX-512-BF16) or fp32"
    if not cpu_has_fast_bf16():
        return "this CPU has neither AMX nor AVX-512-BF16 (bf16 would be emulated); use fp32"
    return None


def with_precision(model, precision: Precision | str):
    """`model` (a MomWorld) with its candidate decoder switched to `precision` at inference;
    its config says so. Returns the same model."""
    precision = Precision(precision)
    cfg = model.config
    scorer = dataclasses.replace(cfg.model.scorer, precision=precision)
    model.config = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, scorer=scorer))
    model.scorer.cfg = scorer
    return model
