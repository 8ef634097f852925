"""The stop-gradient future targets Q*_{t+k} = sg(Encoder(O_{t+k})) (Eq. future_targets),
computed without needless work: no autograd graph (inference mode), the encoder in eval mode
(it has no dropout or batch statistics, so eval computes the same function, with torch's fused
inference kernels), the B*H observations in chunks, and in each chunk the agent and polyline
slots that are padding in every observation of the chunk cut off. Padded slots are masked out
of every attention and never pooled, so cutting them changes the result only by rounding.
"""

from __future__ import annotations

from dataclasses import fields

import torch

from momworld.data.batch import Observation

__all__ = ["encode_targets", "trim_padding"]


def _used_slots(mask: torch.Tensor) -> int:
    """1 + the last slot index valid in any row of mask (n, S); 0 when none is."""
    used = mask.any(dim=0).nonzero()
    return int(used[-1]) + 1 if used.numel() else 0


def trim_padding(obs: Observation) -> Observation:
    """obs (n,) with agent slots A and polylines L cut to the last slot any row uses."""
    a, lines = _used_slots(obs.agent_mask), _used_slots(obs.map_mask)
    cut = {"agents": a, "agent_types": a, "agent_mask": a,
           "map_points": lines, "map_attrs": lines, "map_mask": lines}
    return type(obs)(**{f.name: getattr(obs, f.name)[:, :cut[f.name]] if f.name in cut
                          else getattr(obs, f.name) for f in fields(obs)})


def encode_targets(encoder: torch.nn.Module, obs: Observation, chunk: int = 64) -> torch.Tensor:
    """sg(Encoder(obs)) for obs with leading dims (n,) -> (n, Q, D), a plain tensor (no graph,
    usable in autograd as a constant)."""
    n = obs.lead_shape[0]
    was_training = encoder.training
    encoder.eval()
    try:
        with torch.inference_mode():
            parts = [encoder(trim_padding(_rows(obs, s, min(s + chunk, n))))
                     for s in range(0, n, chunk)]
            out = torch.cat(parts)  # (n, Q, D)
    finally:
        encoder.train(was_training)
    return out.clone()  # an ordinary tensor: inference tensors cannot enter autograd


def _rows(obs: Observation, start: int, end: int) -> Observation:
    return type(obs)(**{f.name: getattr(obs, f.name)[start:end] for f in fields(obs)})
