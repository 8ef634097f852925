"""The stop-gradient future targets Q*_{t+k} = sg(Encoder(O_{t+k})) (Eq. future_targets),
computed without needless work: no autograd graph (inference mode), the encoder in eval mode
(it has no dropout or batch statistics, so eval computes the same function, with torch's fused
inference kernels), and padding skipped. An encoder that can leave the padding slots out
itself (`SceneEncoder.skips_padding`: the vector encoder's `forward_packed` embeds only valid
agents and polylines and runs its transformer on the valid tokens alone) encodes the B*H
observations in chunks that way, embedding a polyline that repeats the same slot of the
previous observation (a standing ego's future frames) only once. For other encoders, each observation's valid agent and
polyline slots are moved to the front (the encoder has no slot positions: its tokens form a
set), the observations are sorted by their number of valid tokens and encoded in chunks, and
in each chunk the slots that are padding in all of its observations are cut off. Padded slots
are masked out of every attention and never pooled, so all this changes the result only by
rounding.
"""

from __future__ import annotations

from dataclasses import fields

import torch

from momworld.data.batch import Observation

__all__ = ["compact_slots", "encode_targets", "trim_padding"]


def _used_slots(mask: torch.Tensor) -> int:
    """1 + the last slot index valid in any row of mask (n, S); 0 when none is."""
    used = mask.any(dim=0).nonzero()
    return int(used[-1]) + 1 if used.numel() else 0


def trim_padding(obs: Observation) -> Observation:
    """obs (n,) with agent slots A and polylines L cut to the last slot any row uses, keeping at
    least one (masked) slot of each: torch's fused eval-mode attention refuses a key-padding mask
    built from a zero-width slot dimension ("mask shape should be (B, L)")."""
    a, lines = max(1, _used_slots(obs.agent_mask)), max(1, _used_slots(obs.map_mask))
    cut = {"agents": a, "agent_types": a, "agent_mask": a,
           "map_points": lines, "map_attrs": lines, "map_mask": lines}
    return type(obs)(**{f.name: getattr(obs, f.name)[:, :cut[f.name]] if f.name in cut
                          else getattr(obs, f.name) for f in fields(obs)})


def compact_slots(obs: Observation) -> Observation:
    """obs (n,) with every row's valid agent slots first, then its padding (same for the
    polylines); the valid slots keep their order."""
    agents = torch.argsort((~obs.agent_mask).to(torch.int8), dim=1, stable=True)  # (n, A)
    lines = torch.argsort((~obs.map_mask).to(torch.int8), dim=1, stable=True)  # (n, L)
    order = {"agents": agents, "agent_types": agents, "agent_mask": agents,
             "map_points": lines, "map_attrs": lines, "map_mask": lines}

    def take(name: str, x: torch.Tensor) -> torch.Tensor:
        if name not in order:
            return x
        idx = order[name].view(*order[name].shape, *([1] * (x.dim() - 2)))
        return torch.take_along_dim(x, idx, dim=1)

    return type(obs)(**{f.name: take(f.name, getattr(obs, f.name)) for f in fields(obs)})


def encode_targets(encoder: torch.nn.Module, obs: Observation, chunk: int = 32,
                   reuse_repeats: bool = True) -> torch.Tensor:
    """sg(Encoder(obs)) for obs with leading dims (n,) -> (n, Q, D), a plain tensor (no graph,
    usable in autograd as a constant); `chunk` observations per encoder call. reuse_repeats:
    content an observation repeats from the one before it (the future frames of a standing
    ego) may be encoded once (`SceneEncoder.forward_packed`)."""
    n = obs.lead_shape[0]
    was_training = encoder.training
    encoder.eval()
    try:
        with torch.inference_mode():
            if getattr(encoder, "skips_padding", False):
                out = torch.cat([encoder.forward_packed(_rows(obs, slice(s, s + chunk)),
                                                        reuse_repeats=reuse_repeats)
                                 for s in range(0, n, chunk)])
            else:
                out = _encode_compacted(encoder, obs, chunk)
    finally:
        encoder.train(was_training)
    return out.clone()  # an ordinary tensor: inference tensors cannot enter autograd


def _encode_compacted(encoder: torch.nn.Module, obs: Observation, chunk: int) -> torch.Tensor:
    """encoder(obs) (n, Q, D) with the slots compacted, the rows sorted by their number of
    valid tokens and the common padding of each chunk cut off."""
    n = obs.lead_shape[0]
    obs = compact_slots(obs)
    tokens = obs.agent_mask.sum(1) + obs.map_mask.sum(1)  # (n,)
    order = torch.argsort(tokens, stable=True)
    out = None
    for s in range(0, n, chunk):
        rows = order[s:s + chunk]
        q = encoder(trim_padding(_rows(obs, rows)))  # (rows, Q, D)
        if out is None:
            out = q.new_empty(n, *q.shape[1:])
        out[rows] = q
    return out


def _rows(obs: Observation, rows: torch.Tensor | slice) -> Observation:
    return type(obs)(**{f.name: getattr(obs, f.name)[rows] for f in fields(obs)})
