"""Inference of the candidate decoder in chunks of candidates (Algorithm 2, lines 5-8).

Every step of the decoder after the context's key/value projection is row-wise in the
candidates, so the N candidates can run through all L layers, the output norm and the heads
one chunk at a time: the activations of a chunk stay in cache and the FFN's hidden buffer is
allocated once per call instead of once per layer for all N rows. The exact path calls the
same kernels with the same layouts as `nn.MultiheadAttention`'s cross-attention path and
`nn.Sequential(Linear, GELU, Linear)`, so its logits are bitwise those of the plain forward
on the CPU kernels tests/model/test_scorer_fast.py runs on. That needs chunks that split the
candidates where the plain forward's kernels split them: torch's CPU flash attention works
in blocks of 256 queries from 768 queries on, so chunks are multiples of `ALIGN` = 256 rows,
start at multiples of it and hold at least `MIN_CHUNK` = 768 (matrices of a few rows take
other kernels, whose rounding differs). The first layer's query projection of the cached
candidate embeddings does not depend on the scene and is cached with them.

A reduced-precision path (bf16 / fp16) casts the decoder layers' matrix products to the lower
precision and keeps the residual stream, the norms, the softmax statistics, the output heads
and the scores in fp32. Its scores rank the candidates only approximately, so by default it
only makes a shortlist (`decode_shortlisted`): each scene's top-K candidates by the
reduced-precision score are decoded again by the exact fp32 path, and the plan is the best of
them by their fp32 scores. On the CPU kernels above the exact rows come out bitwise the
logits of the all-fp32 call (K is rounded up to a chunk the fp32 path may take: a multiple of
`ALIGN`, at least `MIN_CHUNK`), so the chosen candidate is fp32's whenever fp32's winner is in
the shortlist.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["ALIGN", "MIN_CHUNK", "DecoderWeights", "decode_candidates", "decode_shortlisted",
           "first_layer_queries", "shortlist_rows"]

ALIGN = 256  # candidates: chunk sizes and starts are multiples of it
MIN_CHUNK = 768  # candidates


@dataclass
class DecoderWeights:
    """Per-call state of one decoder layer: its module and the context's keys and values,
    each (B, heads, C, D / heads)."""

    layer: nn.Module
    keys: torch.Tensor
    values: torch.Tensor


def first_layer_queries(layer: nn.Module, embeddings: torch.Tensor) -> torch.Tensor:
    """q = W_q LN_1(E_tau) + b_q of the first decoder layer, (N, D); scene-independent."""
    mha = layer.cross_attn
    d = mha.embed_dim
    x = layer.n1(embeddings.unsqueeze(0)).transpose(0, 1)  # (N, 1, D)
    return F.linear(x, mha.in_proj_weight[:d], mha.in_proj_bias[:d]).squeeze(1)


def _context_kv(layer: nn.Module, context: torch.Tensor) -> DecoderWeights:
    """K, V of C_t as `_in_projection_packed` computes them; context (B, C, D)."""
    mha = layer.cross_attn
    d, heads = mha.embed_dim, mha.num_heads
    b, c = context.shape[:2]
    kv = F.linear(context.transpose(0, 1), mha.in_proj_weight[d:], mha.in_proj_bias[d:])
    kv = kv.unflatten(-1, (2, d)).unsqueeze(0).transpose(0, -2).squeeze(-2).contiguous()
    k = kv[0].view(c, b * heads, d // heads).transpose(0, 1).view(b, heads, c, d // heads)
    v = kv[1].view(c, b * heads, d // heads).transpose(0, 1).view(b, heads, c, d // heads)
    return DecoderWeights(layer, k, v)


def _attend(w: DecoderWeights, h: torch.Tensor, q: torch.Tensor | None) -> torch.Tensor:
    """h + CrossAttn(LN_1(h), C_t) for one chunk h (B, n, D); q (n, B, D) precomputed or None."""
    mha = w.layer.cross_attn
    d, heads = mha.embed_dim, mha.num_heads
    b, n = h.shape[:2]
    if q is None:
        q = F.linear(w.layer.n1(h).transpose(0, 1), mha.in_proj_weight[:d],
                     mha.in_proj_bias[:d])  # (n, B, D)
    q = q.reshape(n, b * heads, d // heads).transpose(0, 1).view(b, heads, n, d // heads)
    a = F.scaled_dot_product_attention(q, w.keys, w.values)  # (B, heads, n, D / heads)
    a = a.permute(2, 0, 1, 3).contiguous().view(b * n, d)  # (n B, D)
    a = F.linear(a, mha.out_proj.weight, mha.out_proj.bias).view(n, b, d)
    return h + a.transpose(0, 1)


def _ffn(layer: nn.Module, h: torch.Tensor, hidden: torch.Tensor | None) -> torch.Tensor:
    """h + FFN(LN_2(h)), the hidden activations written into `hidden` (>= B n, F) if given."""
    lin1, act, lin2 = layer.ffn
    b, n, d = h.shape
    if hidden is None or act.approximate != "none":
        return h + layer.ffn(layer.n2(h))
    x = layer.n2(h).view(b * n, d)
    hid = hidden[: b * n]
    torch.addmm(lin1.bias, x, lin1.weight.t(), out=hid)  # = F.linear on 2-D input
    torch._C._nn.gelu_(hid)  # = nn.GELU() (exact erf form)
    return h + torch.addmm(lin2.bias, hid, lin2.weight.t()).view(b, n, d)


def decode_candidates(scorer: nn.Module, embeddings: torch.Tensor, context: torch.Tensor,
                      status: torch.Tensor, first_queries: torch.Tensor | None,
                      chunk: int, dtype: torch.dtype | None = None,
                      extra: torch.Tensor | None = None) -> torch.Tensor:
    """Head logits (B, N, 8) of every candidate, computed `chunk` candidates at a time.

    embeddings E_tau (N, D); context C_t (B, C, D); status s_t (B, 9); first_queries (N, D)
    from `first_layer_queries` or None; dtype None for the exact fp32 path, or torch.bfloat16
    / torch.float16 for reduced-precision matrix products (autocast on the tensors' device);
    extra (B, N, D) a per-candidate term added beside W_s s_t (the candidates' geometry) or
    None.
    """
    if dtype is not None:
        with torch.autocast(embeddings.device.type, dtype=dtype):
            logits = _decode(scorer, embeddings, context, status, None, chunk, extra)
        return logits.float()
    return _decode(scorer, embeddings, context, status, first_queries, chunk, extra)


def _heads(scorer: nn.Module, h: torch.Tensor, status_term: torch.Tensor) -> torch.Tensor:
    """g_r(LN(H) + W_s s_t) (B, n, 8), always in fp32: the scores are close to one another
    and rank the candidates, the heads cost 1/30 of the decoder."""
    with torch.autocast(h.device.type, enabled=False):
        return scorer.heads(scorer.out_norm(h.float()) + status_term.float())


def _chunk_starts(n: int, chunk: int) -> list[int]:
    """First rows of chunks of min(chunk, n) or more rows covering 0..n-1, every start a
    multiple of `ALIGN`; a ragged end is covered by a last chunk that overlaps the one before
    (those rows are computed twice, with equal results)."""
    if n <= chunk:
        return [0]
    starts = list(range(0, n - chunk + 1, chunk))
    return starts + ([(n - chunk) // ALIGN * ALIGN] if n % chunk else [])


def _decode(scorer, embeddings, context, status, first_queries, chunk, extra=None
            ) -> torch.Tensor:
    b, (n, d) = context.shape[0], embeddings.shape
    layers = [_context_kv(layer, context) for layer in scorer.decoder]
    status_term = scorer.status(status).unsqueeze(1)  # (B, 1, D) W_s s_t
    starts = _chunk_starts(n, chunk)
    ends = [start + chunk for start in starts[:-1]] + [n]
    exact = not torch.is_autocast_enabled(embeddings.device.type)
    width = scorer.decoder[0].ffn[0].out_features
    longest = max(end - start for start, end in zip(starts, ends))
    hidden = embeddings.new_empty(b * longest, width) if exact else None  # reused by all
    out = None
    for start, end in zip(starts, ends):
        h = embeddings[start:end].unsqueeze(0).expand(b, -1, -1)  # (B, n, D)
        for i, w in enumerate(layers):
            q = None
            if i == 0 and first_queries is not None:
                q = first_queries[start:end].unsqueeze(1).expand(-1, b, -1)  # (n, B, D)
            h = _attend(w, h, q)
            h = _ffn(w.layer, h, hidden)
        term = status_term if extra is None else status_term + extra[:, start:end]
        logits = _heads(scorer, h, term)  # (B, n, 8)
        if out is None:
            out = logits.new_empty(b, n, logits.shape[-1])
        out[:, start:end] = logits
    return out


def shortlist_rows(top: int, n: int, device: torch.device) -> int:
    """Rows rescored in fp32 for a shortlist of `top` of n candidates: on CPU `top` rounded up
    to a chunk whose fp32 rows are bitwise the full call's (a multiple of `ALIGN`, at least
    `MIN_CHUNK`); n when that is not fewer than n."""
    if device.type == "cpu":
        top = max(MIN_CHUNK, -(-top // ALIGN) * ALIGN)
    return min(top, n)


def decode_shortlisted(scorer: nn.Module, embeddings: torch.Tensor, context: torch.Tensor,
                       status: torch.Tensor, first_queries: torch.Tensor | None, chunk: int,
                       dtype: torch.dtype, top: int, score_fn,
                       extra: torch.Tensor | None = None
                       ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Head logits (B, N, 8) from a reduced-precision pass over all N candidates with each
    scene's `shortlist_rows(top)` best rows by `score_fn` (logits (B, N, 8) -> S (B, N))
    replaced by their exact fp32 logits; and those rows, (B, K) ascending, or None when K
    covers N (then every row is exact fp32)."""
    n = embeddings.shape[0]
    k = shortlist_rows(top, n, embeddings.device)
    if k >= n:
        return _decode(scorer, embeddings, context, status, first_queries, chunk, extra), None
    logits = decode_candidates(scorer, embeddings, context, status, None, chunk, dtype, extra)
    shortlist = score_fn(logits).topk(k, dim=-1).indices.sort(dim=-1).values  # (B, K)
    for b, rows in enumerate(shortlist):  # the rows differ per scene
        queries = None if first_queries is None else first_queries[rows]
        logits[b, rows] = _decode(scorer, embeddings[rows], context[b:b + 1],
                                  status[b:b + 1], queries, min(chunk, k),
                                  None if extra is None else extra[b:b + 1, rows])[0]
    return logits, shortlist
