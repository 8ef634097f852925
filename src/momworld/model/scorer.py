"""Candidate planning (Algorithm 2, Eqs. app_fwm_cross_attention, app_candidate_score) and its
losses (PROTOCOLS.md section 4).

The scene-independent part (f_tau, the candidate interaction and the first decoder layer's
query projection of E_tau) is computed once at inference and cached; the cache is dropped on
`train()` and whenever a parameter or the vocabulary changes in place (optimizer steps,
`load_state_dict`). Inference without gradients decodes the candidates in chunks
(`momworld.model.decoder_inference`): bitwise the plain forward's scores in fp32, or with
bf16 / fp16 matrix products when `model.scorer.precision` asks for them; then the top
`model.scorer.rescore_top` candidates of each scene are rescored in fp32 and the plan is the
best of those (0: the reduced-precision ranking alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from momworld.data.batch import SubScore
from momworld.model.candidate_geometry import geometry_feature_count
from momworld.model.config import CandidateInteraction, ModelConfig, Precision
from momworld.model.decoder_inference import (decode_candidates, decode_shortlisted,
                                               first_layer_queries)
from momworld.model.encoder import ego_feature_count, mlp
from momworld.model.moflow import phi

__all__ = ["PAPER_SCORE_WEIGHTS", "CandidateScorer", "ScoreOutput", "aggregate_score",
           "imitation_target", "plan_loss"]

NUM_HEADS = 1 + len(SubScore)  # imitation + 7 sub-scores


@dataclass
class ScoreOutput:
    """candidate_index (N',) rows of the vocabulary that were scored (all N at inference, a
    random half under vocabulary dropout); imitation_logits (B, N'); subscore_logits
    (B, N', 7) in `SubScore` order; scores S (B, N'); best (B,) vocabulary row of argmax S.

    With extra per-scene candidates (`model.scorer.route_candidates`: K of them, after the
    vocabulary's rows in imitation_logits, subscore_logits and scores, which are then
    (B, N' + K, ...); a scene's invalid ones score -inf): best is the best vocabulary row,
    chosen (B, T, 3) the plan, the best of all, from_extra (B,) whether it is an extra one,
    and extra (B, K, T, 3) / extra_valid (B, K) those candidates. Without them all four are
    None (the plan is the vocabulary row `best`)."""

    candidate_index: torch.Tensor
    imitation_logits: torch.Tensor
    subscore_logits: torch.Tensor
    scores: torch.Tensor
    best: torch.Tensor
    chosen: torch.Tensor | None = None
    from_extra: torch.Tensor | None = None
    extra: torch.Tensor | None = None
    extra_valid: torch.Tensor | None = None


PAPER_SCORE_WEIGHTS = (0.10, 0.10, 0.90, 0.20, 6.0)  # TLC, NC, DAC, DDC, progress


def aggregate_score(imitation_logits: torch.Tensor, subscore_logits: torch.Tensor,
                    imitation_weight: float = 0.03,
                    score_weights: tuple[float, ...] = PAPER_SCORE_WEIGHTS) -> torch.Tensor:
    """Eq. app_candidate_score, (B, N) and (B, N, 7) -> (B, N): `imitation_weight` x log
    pi_imi, then `score_weights` on log p of TLC, NC, DAC and DDC and on log(7 TTC + 7 EP +
    3 LK). The defaults are the paper's coefficients (0.03; 0.10, 0.10, 0.90, 0.20, 6.0);
    presets may set others (`ScorerConfig.imitation_weight`, `ScorerConfig.score_weights`)."""
    w_tlc, w_nc, w_dac, w_ddc, w_progress = score_weights
    log_pi = torch.log_softmax(imitation_logits, dim=-1)
    log_p = nn.functional.logsigmoid(subscore_logits)
    p = torch.sigmoid(subscore_logits)
    progress = 7.0 * p[..., SubScore.TTC] + 7.0 * p[..., SubScore.EP] + 3.0 * p[..., SubScore.LK]
    return (imitation_weight * log_pi + w_tlc * log_p[..., SubScore.TLC]
            + w_nc * log_p[..., SubScore.NC] + w_dac * log_p[..., SubScore.DAC]
            + w_ddc * log_p[..., SubScore.DDC] + w_progress * torch.log(progress))


def imitation_target(candidates: torch.Tensor, expert: torch.Tensor, sigma: float,
                     stride: int, extra: torch.Tensor | None = None,
                     extra_valid: torch.Tensor | None = None) -> torch.Tensor:
    """softmax_i(-sum_k ||vocab_i[k] - gt[k]||^2 / sigma) over xy at every `stride`-th
    waypoint (the 0.5 s grid). candidates (N, T, 3), expert (B, T, 3) -> (B, N); with extra
    per-sample candidates (B, K, T, 3) (their invalid ones, extra_valid (B, K) False, get no
    share) the softmax runs over both -> (B, N + K)."""
    idx = torch.arange(stride - 1, candidates.shape[1], stride, device=candidates.device)
    c = candidates[:, idx, :2].flatten(1)  # (N, K*2)
    e = expert[:, idx, :2].flatten(1)  # (B, K*2)
    dist = torch.cdist(e, c).square()  # (B, N)
    if extra is not None:
        d = (extra[:, :, idx, :2].flatten(2) - e[:, None]).square().sum(-1)  # (B, K)
        if extra_valid is not None:
            d = torch.where(extra_valid, d, torch.full_like(d, float("inf")))
        dist = torch.cat([dist, d.to(dist.dtype)], dim=1)
    return torch.softmax(-dist / sigma, dim=-1)


def plan_loss(out: ScoreOutput, candidates: torch.Tensor, expert: torch.Tensor,
              candidate_scores: torch.Tensor | None, weights: tuple[float, ...], sigma: float,
              stride: int, scores_valid: torch.Tensor | None = None,
              imitation_valid: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """L_plan terms: CE for imitation, weighted BCE per sub-score (NC, DDC targets binarised
    0.5 -> 0). candidates (N', T, 3) the scored rows; candidate_scores (B, N, 7) over the whole
    vocabulary or None (then the BCE terms are absent); scores_valid (B,) bool or None (all):
    the BCE terms average over the valid samples only (0 when none is); imitation_valid (B,)
    bool or None (all): the same for the imitation term. Extra per-sample candidates in `out`
    (`model.scorer.route_imitation`) join the imitation term's softmax; the BCE terms stay on
    the vocabulary rows (the only ones with sub-score targets)."""
    target = imitation_target(candidates, expert, sigma, stride, getattr(out, "extra", None),
                              getattr(out, "extra_valid", None))
    log_pi = torch.log_softmax(out.imitation_logits, dim=-1)
    ce = -(target * log_pi).sum(-1)  # (B,)
    if imitation_valid is not None and not bool(imitation_valid.all()):
        ce = ce[imitation_valid] if bool(imitation_valid.any()) else ce[:0]
    terms = {"imitation": ce.mean() if ce.numel() else out.imitation_logits.sum() * 0.0}
    if candidate_scores is None:
        return terms
    scores = candidate_scores[:, out.candidate_index]  # (B, N', 7)
    logits = out.subscore_logits[:, :scores.shape[1]]
    if scores_valid is not None and not bool(scores_valid.all()):
        scores, logits = scores[scores_valid], logits[scores_valid]
    for sub in SubScore:
        t = scores[..., sub]
        if sub in (SubScore.NC, SubScore.DDC):
            t = (t > 0.75).to(t.dtype)
        if t.numel() == 0:  # no sample of the batch has its own scores
            bce = out.subscore_logits[..., sub].sum() * 0.0
        else:
            bce = nn.functional.binary_cross_entropy_with_logits(logits[..., sub], t)
        terms[f"bce_{sub.name.lower()}"] = weights[sub] * bce
    return terms


class _InducedInteraction(nn.Module):
    """Candidate interaction by induced-set attention: M inducing points summarise the N
    candidates, every candidate attends back to them. O(N M D) instead of O(N^2 D)."""

    def __init__(self, d: int, heads: int, ffn: int, points: int) -> None:
        super().__init__()
        self.inducing = nn.Parameter(torch.randn(points, d) * 0.02)
        self.gather = nn.MultiheadAttention(d, heads, batch_first=True)
        self.scatter = nn.MultiheadAttention(d, heads, batch_first=True)
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.ffn = mlp(d, ffn, d)

    def summary(self, e: torch.Tensor) -> torch.Tensor:
        """(1, M, D): the inducing points' summary of the candidates E (N, D)."""
        x = self.n1(e.unsqueeze(0))
        return self.gather(self.inducing.unsqueeze(0), x, x, need_weights=False)[0]

    def attend(self, x: torch.Tensor, summary: torch.Tensor) -> torch.Tensor:
        """Candidates x (S, n, D) attend to a summary (S or 1, M, D) -> (S, n, D)."""
        summary = summary.expand(x.shape[0], -1, -1)
        x = x + self.scatter(self.n2(x), summary, summary, need_weights=False)[0]
        return x + self.ffn(self.n3(x))

    def forward(self, e: torch.Tensor) -> torch.Tensor:
        return self.attend(e.unsqueeze(0), self.summary(e)).squeeze(0)  # (N, D)


class _DecoderLayer(nn.Module):
    """Candidate queries cross-attend to C_t (Eq. app_fwm_cross_attention), then an FFN."""

    def __init__(self, d: int, heads: int, ffn: int) -> None:
        super().__init__()
        self.n1, self.n2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.cross_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.ffn = mlp(d, ffn, d)

    def forward(self, h: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        h = h + self.cross_attn(self.n1(h), context, context, need_weights=False)[0]
        return h + self.ffn(self.n2(h))


def _is_identity(index: torch.Tensor, n: int) -> bool:
    """Whether `index` (N',) is 0, 1, ..., n - 1."""
    return index.shape[0] == n and bool((index == torch.arange(n, device=index.device)).all())


class CandidateScorer(nn.Module):
    def __init__(self, cfg: ModelConfig, num_waypoints: int) -> None:
        super().__init__()
        d = cfg.dim
        self.cfg = cfg.scorer
        self.candidate_encoder = mlp(num_waypoints * 4, cfg.ffn, d)  # f_tau
        self.interaction = _InducedInteraction(d, cfg.heads, cfg.ffn, cfg.scorer.inducing_points)
        self.decoder = nn.ModuleList(_DecoderLayer(d, cfg.heads, cfg.ffn)
                                     for _ in range(cfg.scorer.decoder_layers))
        self.status = nn.Linear(ego_feature_count(cfg), d)  # W_s
        # where each candidate goes in the scene (`candidate_geometry`), added beside W_s s_t
        self.geometry = (mlp(geometry_feature_count(num_waypoints, cfg.scorer.clearance_min),
                             cfg.ffn, d)
                         if cfg.scorer.candidate_geometry else None)
        self.out_norm = nn.LayerNorm(d)
        # g_r for r in R: one hidden layer shared by the eight heads, then one output each. A
        # purely linear head would add the same W_s s_t term to every candidate's logit, so the
        # ego status could never change the ranking; the non-linearity lets it interact with
        # each candidate's features.
        self.heads = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, NUM_HEADS))
        self._cache: tuple[tuple, torch.Tensor, torch.Tensor] | None = None

    def train(self, mode: bool = True) -> CandidateScorer:
        self._cache = None
        return super().train(mode)

    def _embed(self, vocab: torch.Tensor) -> torch.Tensor:
        e = self.candidate_encoder(phi(vocab).flatten(1))  # (N, T*4) -> (N, D)
        if self.cfg.interaction == CandidateInteraction.NONE:
            return e
        return self.interaction(e)

    def _embed_extra(self, extra: torch.Tensor, scored: torch.Tensor) -> torch.Tensor:
        """E (B, K, D) of per-scene candidates (B, K, T, 3), set among the scored vocabulary
        rows (N', T, 3): each attends to the inducing summary of those rows, which it does not
        change (the vocabulary's own embeddings stay as they are)."""
        e = self.candidate_encoder(phi(extra).flatten(2))  # (B, K, D)
        if self.cfg.interaction == CandidateInteraction.NONE:
            return e
        base = self.candidate_encoder(phi(scored).flatten(1))  # (N', D)
        return self.interaction.attend(e, self.interaction.summary(base))

    def candidate_features(self, vocab: torch.Tensor) -> torch.Tensor:
        """E_tau (N, D); cached outside training."""
        if self.training:
            return self._embed(vocab)
        return self._cached(vocab)[0]

    def _cached(self, vocab: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(E_tau (N, D), the first decoder layer's queries W_q LN_1(E_tau) + b_q (N, D))."""
        first = self.decoder[0]
        params = [*self.candidate_encoder.parameters(), *self.interaction.parameters(),
                  first.n1.weight, first.n1.bias, first.cross_attn.in_proj_weight,
                  first.cross_attn.in_proj_bias]
        key = (vocab.data_ptr(), vocab._version, tuple(vocab.shape),
               tuple((p.data_ptr(), p._version) for p in params))
        if self._cache is None or self._cache[0] != key:
            with torch.no_grad():
                e = self._embed(vocab)
                self._cache = (key, e, first_layer_queries(first, e))
        return self._cache[1], self._cache[2]

    def _decode(self, e: torch.Tensor, context: torch.Tensor,
                status: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        """The plain forward (training, and whenever gradients are on): head logits
        (B, N', 8) from E_tau (N', D) (or per scene, (B, N', D)), C_t (B, C, D) and s_t
        (B, 9); extra (B, N', D) the candidates' geometry term or None."""
        h = e if e.dim() == 3 else e.unsqueeze(0).expand(context.shape[0], -1, -1)
        for layer in self.decoder:
            h = layer(h, context)
        h = self.out_norm(h) + self.status(status).unsqueeze(1)  # h_{t,i} = H + W_s s_t
        if extra is not None:
            h = h + extra
        return self.heads(h)  # (B, N', 8)

    def geometry_term(self, geometry: torch.Tensor | None) -> torch.Tensor | None:
        """(B, N', D) from the `candidate_geometry` features (B, N', F); None without."""
        if self.geometry is None:
            return None
        if geometry is None:
            raise ValueError("model.scorer.candidate_geometry=true: the scorer needs the "
                             "candidates' geometry features")
        return self.geometry(geometry)

    def _decode_inference(self, vocab: torch.Tensor, candidate_index: torch.Tensor,
                          context: torch.Tensor, status: torch.Tensor,
                          offset: torch.Tensor | None = None,
                          extra: torch.Tensor | None = None
                          ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Head logits (B, N', 8) of the rows `candidate_index`, chunked, at `cfg.precision`;
        and the rows (B, K) into them the plan is chosen from (None: all), the shortlist
        ranked by S + offset (N',)."""
        e, first_queries = self._cached(vocab)
        if not _is_identity(candidate_index, e.shape[0]):
            e, first_queries = e[candidate_index], first_queries[candidate_index]
        n = e.shape[0]
        chunk = min(n, self.cfg.inference_chunk) if e.device.type == "cpu" else n
        dtype = {Precision.FP32: None, Precision.BF16: torch.bfloat16,
                 Precision.FP16: torch.float16}[self.cfg.precision]
        if dtype is None or self.cfg.rescore_top == 0:
            return decode_candidates(self, e, context, status, first_queries, chunk, dtype,
                                     extra), None

        def score(logits: torch.Tensor) -> torch.Tensor:
            s = aggregate_score(logits[..., 0], logits[..., 1:], self.cfg.imitation_weight,
                                self.cfg.score_weights)
            return s if offset is None else s + offset.to(s.dtype)

        return decode_shortlisted(self, e, context, status, first_queries, chunk, dtype,
                                  self.cfg.rescore_top, score, extra)

    def forward(self, vocab: torch.Tensor, context: torch.Tensor, status: torch.Tensor,
                candidate_index: torch.Tensor,
                score_offset: torch.Tensor | None = None,
                geometry: torch.Tensor | None = None,
                extra_candidates: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]
                | None = None) -> ScoreOutput:
        """vocab (N, T, 3); context C_t (B, C, D); status s_t (B, 9); candidate_index (N',);
        score_offset (N,) added to every scene's S of those rows (the imitation prior's
        correction) or None; geometry (B, N', F) the `candidate_geometry` features of those
        rows (needed with `candidate_geometry`, else ignored); extra_candidates: per-scene ones
        scored beside them, (candidates (B, K, T, 3), valid (B, K) bool, their geometry
        features (B, K, F) or None), or None (see `ScoreOutput`)."""
        offset = None if score_offset is None else score_offset[candidate_index]  # (N',)
        extra = self.geometry_term(geometry)
        shortlist = None
        if self.training:
            logits = self._decode(self._embed(vocab[candidate_index]), context, status, extra)
        elif not torch.is_grad_enabled():
            logits, shortlist = self._decode_inference(vocab, candidate_index, context, status,
                                                       offset, extra)
        else:
            logits = self._decode(self.candidate_features(vocab)[candidate_index], context,
                                  status, extra)
        n = logits.shape[1]
        if extra_candidates is not None:
            cands, valid, extra_geometry = extra_candidates
            extra_logits = self._decode(self._embed_extra(cands, vocab[candidate_index]),
                                        context, status, self.geometry_term(extra_geometry))
            # an invalid row takes no share of pi_imi and can never be chosen
            extra_logits = extra_logits.clone()
            extra_logits[..., 0] = torch.where(valid, extra_logits[..., 0],
                                               torch.full_like(extra_logits[..., 0], -1e4))
            logits = torch.cat([logits, extra_logits], dim=1)  # (B, N' + K, 8)
        imitation, sub = logits[..., 0], logits[..., 1:]
        scores = aggregate_score(imitation, sub, self.cfg.imitation_weight,
                                 self.cfg.score_weights)
        if offset is not None:
            pad = scores.new_zeros(scores.shape[1] - n)
            scores = scores + torch.cat([offset.to(scores.dtype), pad])
        if extra_candidates is not None:
            scores = torch.cat([scores[:, :n], torch.where(
                valid, scores[:, n:], torch.full_like(scores[:, n:], float("-inf")))], dim=1)
        own = scores[:, :n]
        if shortlist is None:
            best = own.argmax(dim=-1)  # (B,)
        else:  # the best of the fp32-rescored rows
            best = shortlist.gather(1, own.gather(1, shortlist).argmax(-1, keepdim=True))[:, 0]
        out = ScoreOutput(candidate_index, imitation, sub, scores, candidate_index[best])
        if extra_candidates is not None:
            k = scores[:, n:].argmax(dim=-1)  # (B,)
            rows = torch.arange(len(k), device=k.device)
            out.from_extra = scores[rows, n + k] > own[rows, best]
            out.chosen = torch.where(out.from_extra[:, None, None], cands[rows, k],
                                     vocab[out.best].to(cands.dtype))
            out.extra, out.extra_valid = cands, valid
        return out
