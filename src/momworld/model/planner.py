"""MomWorld: encoder -> MoLWM -> FWM -> candidate scoring -> MoFlow + HARF.

`forward(batch) -> MomWorldOutput` reads only `batch.inputs` (never future targets);
`loss(batch, output) -> (total, terms)` implements Eq. total_loss with every term separate.

Training path of the refined plan: the base plan tau0 chosen by the scorer (a vocabulary row,
so it carries no gradient) is refined by the same J-step Euler solver as at inference; L_tau
back-propagates through the solver into v_theta, the HARF gate b and the conditioning (p0,
M_t). L_FM uses one eps ~ U(0, 1) per sample on the path from X0 = phi(tau0) to X1 = phi(tau*).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import torch
from torch import nn

from momworld.data.batch import Batch, Observation, PlannerInputs
from momworld.model.candidate_geometry import candidate_geometry, scene_candidate_geometry
from momworld.model.encoder import build_encoder, ego_status_features
from momworld.model.harf import ResidualFusion, wrap_angle
from momworld.model.memory import FutureWorldMemory
from momworld.model.moflow import VectorField, euler_midpoint, flow_path, phi, phi_inverse
from momworld.model.molwm import MoLWM, WorldRollout
from momworld.model.route_candidates import route_candidates
from momworld.model.scorer import CandidateScorer, ScoreOutput, imitation_target, plan_loss
from momworld.model.target_encoding import encode_targets
from momworld.model.validation import check_inputs, check_targets, check_vocabulary

# buffers a checkpoint may lack (written by an older version): they load as zeros
OPTIONAL_BUFFERS = ("imitation_prior_sum", "imitation_prior_count")

if TYPE_CHECKING:  # momworld.config imports this package
    from momworld.config import MomWorldConfig

__all__ = ["MomWorld", "MomWorldOutput"]


@dataclass
class MomWorldOutput:
    """scene_queries Q_t (B, Q, D); rollout {(z_k, p_k)} with gates, or None without FWM;
    memory M_t (B, H, D) or None; score: candidate scoring (indices, logits, S);
    base_plan tau0 (B, T, 3); flow_plan tau_hat (B, T, 3) or None without MGRF;
    refined_plan tau~ (B, T, 3) (= base_plan without MGRF)."""

    scene_queries: torch.Tensor
    rollout: WorldRollout | None
    memory: torch.Tensor | None
    score: ScoreOutput
    base_plan: torch.Tensor
    flow_plan: torch.Tensor | None
    refined_plan: torch.Tensor
    # the rollout L_world is computed on when it differs from `rollout` (training with
    # model.world.encoder_gradient=false: the same MoLWM run from detached scene queries)
    loss_rollout: WorldRollout | None = None

    @property
    def scores(self) -> torch.Tensor:
        """S (B, N') over `score.candidate_index`; (B, N' + K) with K route candidates after
        them (`ScoreOutput`)."""
        return self.score.scores

    @property
    def subscore_probs(self) -> torch.Tensor:
        """Sub-score probabilities (B, N', 7) (N' + K rows with route candidates), `SubScore`
        order."""
        return torch.sigmoid(self.score.subscore_logits)

    @property
    def imitation_probs(self) -> torch.Tensor:
        return torch.softmax(self.score.imitation_logits, dim=-1)


class MomWorld(nn.Module):
    def __init__(self, config: MomWorldConfig, vocab: torch.Tensor) -> None:
        super().__init__()
        self.config = config
        m, d = config.model, config.data
        check_vocabulary(vocab, config)
        self.register_buffer("vocab", vocab.detach().to(torch.float32).clone())  # (N, T, 3)
        # the imitation prior: the sum of the imitation targets over every training sample the
        # loss has seen, and their number (`imitation_prior_excess`, model.scorer.prior_correction)
        n = vocab.shape[0]
        self.register_buffer("imitation_prior_sum", torch.zeros(n, dtype=torch.float64))
        self.register_buffer("imitation_prior_count", torch.zeros((), dtype=torch.float64))
        self.encoder = build_encoder(m)
        self.world = MoLWM(m, m.encoder.num_queries, d.max_agents)
        self.memory = FutureWorldMemory(m)
        self.scorer = CandidateScorer(m, d.num_waypoints)
        self.vector_field = VectorField(m, d.num_waypoints)
        self.fusion = ResidualFusion(m.refine)

    # --- the pieces (also timed one by one by `momworld bench planner`) -------------------

    def encode(self, obs: Observation) -> torch.Tensor:
        """Q_t (B, Q, D)."""
        return self.encoder(obs)

    def imagine(self, queries: torch.Tensor, prev_queries: torch.Tensor,
                history_valid: torch.Tensor):
        """Eqs. app_temporal_fallback, world_init, LWR, FWM -> (rollout, M_t) or (None, None)."""
        if not self.config.model.world.fwm:
            return None, None
        rollout = self._rollout(queries, prev_queries, history_valid)
        dt, h = self.config.data.rollout_interval, self.config.data.rollout_steps
        memory = self.memory(rollout, self.world.horizon_embedding(h, dt))
        return rollout, memory

    def _rollout(self, queries: torch.Tensor, prev_queries: torch.Tensor,
                 history_valid: torch.Tensor) -> WorldRollout:
        """Eqs. app_temporal_fallback, world_init and LWR: the rollout from (Q_t, Q_{t-1})."""
        v = history_valid.to(queries.dtype)[:, None, None]
        prev_in = v * prev_queries + (1.0 - v) * queries  # Q_{t-1}^in
        state = self.world.initial(queries.mean(1), prev_in.mean(1))
        dt, h = self.config.data.rollout_interval, self.config.data.rollout_steps
        return self.world.imagine(state, h, dt)

    def candidate_index(self) -> torch.Tensor:
        """All rows at inference; a random half (vocabulary dropout) in training."""
        n = self.vocab.shape[0]
        if not self.training:
            return torch.arange(n, device=self.vocab.device)
        keep = max(1, int(round(n * self.config.model.scorer.vocab_keep)))
        return torch.randperm(n, device=self.vocab.device)[:keep].sort().values

    def score(self, queries: torch.Tensor, memory: torch.Tensor | None,
              obs: Observation) -> ScoreOutput:
        context = queries if memory is None else torch.cat([queries, memory], dim=1)  # C_t
        sc = self.config.model.scorer
        excess = self.imitation_prior_excess() if sc.prior_correction > 0 else None
        offset = None  # S_i - w tau max(0, log(N prior_i)) (clipped logit adjustment), added
        if excess is not None:  # in the scorer, so that a bf16 shortlist ranks by it too
            offset = -(sc.imitation_weight * sc.prior_correction * excess)
        enc = self.config.model.encoder
        status = ego_status_features(obs, enc.lane_features, enc.route_features, enc.route_light)
        index = self.candidate_index()
        interval = self.config.data.waypoint_interval
        geometry = None
        if sc.candidate_geometry:
            geometry = candidate_geometry(self.vocab[index], obs, interval, sc.red_at_front,
                                          sc.clearance_min)
        extra = None
        if sc.route_candidates and (sc.route_imitation or not self.training):
            cands, valid = route_candidates(obs, self.vocab.shape[1], interval,
                                            sc.route_lane_change)
            cands = cands.to(self.vocab.dtype)
            extra_geometry = (scene_candidate_geometry(cands, obs, interval, sc.red_at_front,
                                                       sc.clearance_min)
                              if sc.candidate_geometry else None)
            extra = (cands, valid, extra_geometry)
        return self.scorer(self.vocab, context, status, index, offset, geometry, extra)

    def imitation_prior_excess(self) -> torch.Tensor | None:
        """max(0, log(N prior_i)) (N,): how far each vocabulary entry's share of the training
        split's imitation targets (accumulated by `loss` in training) exceeds the uniform
        share 1 / N, in log units; None before training has seen a sample.

        Why: the imitation head is a classifier over the vocabulary, and its argmax favours
        entries with a large share of the training targets. Standing still is the most common
        future of the SUMO world and all standing futures are one point, so a handful of stop
        entries hold ~25 % of the targets while a moving future is shared among hundreds of
        entries; an uncertain head (an unseen network) then plans to stop. Subtracting tau
        times this excess from log pi_imi is post-hoc logit adjustment (Menon et al., ICLR
        2021), clipped at the uniform share: common entries are discounted, rare ones are not
        promoted (unclipped, the entries no training future was near, e.g. off the road, gain
        the most)."""
        count = float(self.imitation_prior_count)
        if count <= 0:
            return None
        n = self.imitation_prior_sum.shape[0]
        share = self.imitation_prior_sum / self.imitation_prior_sum.sum().clamp(min=1e-12)
        return torch.log((n * share).clamp(min=1e-12)).clamp(min=0.0).float()

    def flow_context(self, rollout: WorldRollout | None, memory: torch.Tensor | None):
        p0 = None if rollout is None else rollout.initial.momentum
        return self.vector_field.context(p0, memory)

    def refine(self, base_plan: torch.Tensor, context: torch.Tensor | None):
        """Eqs. euler_flow, flow_output, bounded_residual, residual_fusion ->
        (tau_hat, tau~) or (None, tau0) without MGRF."""
        f = self.config.model.flow
        if not f.enabled:
            return None, base_plan
        x0 = phi(base_plan.detach(), f.pos_scale)
        x1 = euler_midpoint(lambda x, eps: self.vector_field(x, eps, context), x0, f.euler_steps)
        flow_plan = phi_inverse(x1, f.pos_scale)
        return flow_plan, self.fusion(flow_plan, base_plan.detach())

    # --- public API -------------------------------------------------------------------------

    def plan(self, current: Observation, queries: torch.Tensor, prev_queries: torch.Tensor,
             history_valid: torch.Tensor) -> MomWorldOutput:
        """Plan from already encoded scene queries (the streaming planner's entry point)."""
        rollout, memory = self.imagine(queries, prev_queries, history_valid)
        score = self.score(queries, memory, current)
        base = self.vocab[score.best] if score.chosen is None else score.chosen  # (B, T, 3)
        flow_plan, refined = self.refine(base, self.flow_context(rollout, memory))
        loss_rollout = None
        if rollout is not None and self.training and not self.config.model.world.encoder_gradient:
            loss_rollout = self._rollout(queries.detach(), prev_queries.detach(), history_valid)
        return MomWorldOutput(queries, rollout, memory, score, base, flow_plan, refined,
                              loss_rollout)

    def forward(self, batch: Batch | PlannerInputs) -> MomWorldOutput:
        inputs = batch.inputs if isinstance(batch, Batch) else batch
        check_inputs(inputs, self.config)
        if self.training and self.encoder.skips_padding:  # both frames in one call, padding
            # skipped (equal to two `encode` calls up to rounding)
            b = inputs.current.lead_shape[0]
            both = self.encoder.forward_packed(_concat(inputs.current, inputs.history))
            queries, prev = both[:b], both[b:]
        else:
            queries = self.encode(inputs.current)
            prev = self.encode(inputs.history)
        return self.plan(inputs.current, queries, prev, inputs.history_valid)

    def loss(self, batch: Batch, output: MomWorldOutput) -> tuple[torch.Tensor, dict]:
        """Eq. total_loss: L = L_percep + L_plan + L_world + L_MoFlow. Returns the total and
        every term (sub-score BCE terms absent when the batch has no candidate targets;
        `subscores_present` says which).

        How each term is reduced (the one place where this is written down):

        term          paper                  per element            reduction
        percep        L_percep               -                      0 (vector encoder: no heads)
        imitation     L_plan                 CE over N' rows        sum over N', mean over B
        bce_*         L_plan                 BCE per row            mean over B, N'; x weight
        future        Eq. app_future_loss    smooth-L1 (1 - cos)    mean over B, H, Q, D (1)
        momentum      Eq. app_momentum_loss  L1 norm over D         mean over B, H (as the paper)
        aux ego       Eq. app_auxiliary_loss L1 over x, y, sin, cos, v   mean over B, H
        aux agent     Eq. app_auxiliary_loss L1 over 6 states     mean over present agents (2)
        aux presence  Eq. app_auxiliary_loss BCE per slot         mean over B, H, A
        fm            Eq. flow_loss          squared L2 over 4 ch.  mean over B, T (3)
        traj          Eq. app_trajectory_loss L1 over x, y, psi    mean over B, T (as the paper)

        (1) d_Q is left open by the paper; a mean keeps it independent of Q and D.
        (2) absent agent slots carry no error. (3) the paper's norm is over the whole X (T, 4);
        per waypoint, as L_tau, it does not grow with T (12 waypoints here, 40 in NAVSIM).

        world = future + 0.5 momentum + 0.2 aux (Eq. world_loss), moflow = fm + traj
        (Eq. moflow_loss), total = percep + plan + world + moflow (Eq. total_loss)."""
        tg = batch.targets
        check_targets(tg, self.config)
        m = self.config.model
        zero = output.scene_queries.new_zeros(())
        terms: dict[str, torch.Tensor] = {
            "percep": self.encoder.perception_loss(batch.inputs.current, output.scene_queries)}
        stride = max(1, round(m.scorer.imitation_interval / self.config.data.waypoint_interval))
        plan_terms = plan_loss(output.score, self.vocab[output.score.candidate_index],
                               tg.trajectory, tg.candidate_scores, m.scorer.subscore_weights,
                               m.scorer.imitation_sigma, stride, tg.candidate_scores_valid,
                               tg.trajectory_valid)
        terms.update(plan_terms)
        terms["plan"] = sum(plan_terms.values())
        if self.training:  # the imitation prior over the whole vocabulary (no gradient)
            with torch.no_grad():
                t = imitation_target(self.vocab, tg.trajectory.to(self.vocab.dtype),
                                     m.scorer.imitation_sigma, stride)  # (B, N)
                if tg.trajectory_valid is not None:
                    t = t[tg.trajectory_valid]
                self.imitation_prior_sum += t.sum(0).to(self.imitation_prior_sum.dtype)
                self.imitation_prior_count += t.shape[0]
        terms["subscores_present"] = zero + float(tg.candidate_scores is not None)
        terms.update(self._world_terms(batch, output, zero))
        terms.update(self._flow_terms(tg.trajectory, output, zero, tg.trajectory_valid))
        total = terms["percep"] + terms["plan"] + terms["world"] + terms["moflow"]
        terms["total"] = total
        return total, terms

    def _world_terms(self, batch: Batch, output: MomWorldOutput, zero) -> dict:
        w = self.config.model.world
        if output.rollout is None:
            return {"future": zero, "momentum": zero, "aux": zero, "world": zero}
        tg = batch.targets
        b, h = tg.future_ego.shape[:2]
        # Eq. future_targets: Q*_{t+k} = sg(Encoder(O_{t+k})), no graph, padding cut off
        future_q = encode_targets(self.encoder, tg.future_observations.flatten())
        future_q = future_q.view(b, h, *future_q.shape[1:])  # (B, H, Q, D)
        rollout = output.rollout if output.loss_rollout is None else output.loss_rollout
        t = self.world.loss(rollout, output.scene_queries, future_q, tg.future_ego,
                            tg.future_agents, tg.future_presence)
        t["world"] = (w.future_weight * t["future"] + w.momentum_weight * t["momentum"]
                      + w.aux_weight * t["aux"])
        return t

    def _flow_terms(self, expert: torch.Tensor, output: MomWorldOutput, zero,
                    valid: torch.Tensor | None = None) -> dict:
        """L_MoFlow over the samples whose trajectory is an example (`valid` (B,) bool, None:
        all); 0 when none is."""
        f = self.config.model.flow
        if output.flow_plan is None:
            return {"fm": zero, "traj": zero, "moflow": zero}
        x0 = phi(output.base_plan.detach(), f.pos_scale)
        x1 = phi(expert, f.pos_scale)
        eps = torch.rand(x0.shape[0], device=x0.device, dtype=x0.dtype)
        context = self.flow_context(output.rollout, output.memory)
        v = self.vector_field(flow_path(x0, x1, eps), eps, context)
        fm_rows = (v - (x1 - x0)).square().sum(-1)  # Eq. flow_loss, (B, ...)
        diff = output.refined_plan - expert
        diff = torch.cat([diff[..., :2], wrap_angle(diff[..., 2:3])], dim=-1)
        traj_rows = diff.abs().sum(-1)  # Eq. app_trajectory_loss
        if valid is not None and not bool(valid.all()):
            if not bool(valid.any()):
                return {"fm": v.sum() * 0.0, "traj": output.refined_plan.sum() * 0.0,
                        "moflow": v.sum() * 0.0 + output.refined_plan.sum() * 0.0}
            fm_rows, traj_rows = fm_rows[valid], traj_rows[valid]
        fm, traj = fm_rows.mean(), traj_rows.mean()
        return {"fm": fm, "traj": traj, "moflow": fm + traj}

    # --- optimisation -----------------------------------------------------------------------

    def optimizer_groups(self, lr: float) -> list[dict]:
        """Parameter groups for the optimiser: the vector field at lr x model.flow.lr_scale,
        the HARF gate b at lr x model.refine.gate_lr_scale, everything else at lr."""
        m = self.config.model
        field = list(self.vector_field.parameters())
        gate = [self.fusion.gate_logit]
        special = {id(p) for p in field + gate}
        rest = [p for p in self.parameters() if id(p) not in special]
        return [{"params": rest, "lr": lr, "name": "model"},
                {"params": field, "lr": lr * m.flow.lr_scale, "name": "vector_field"},
                {"params": gate, "lr": lr * m.refine.gate_lr_scale, "name": "harf_gate"}]

    # --- checkpoints ------------------------------------------------------------------------

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        """Checkpoints written before the imitation prior existed load with an empty prior
        (no correction)."""
        for name in OPTIONAL_BUFFERS:
            key = prefix + name
            if key not in state_dict:
                state_dict[key] = torch.zeros_like(getattr(self, name))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def save(self, path) -> None:
        from momworld.model.io import save_model

        save_model(self, path)

    @classmethod
    def load(cls, path, config: MomWorldConfig | None = None,
             map_location: str | torch.device = "cpu") -> MomWorld:
        from momworld.model.io import load_model

        return load_model(path, config, map_location)


def _concat(a: Observation, b: Observation) -> Observation:
    """Two observations with leading dims (B,) -> one with (2B,), a's rows first."""
    return type(a)(**{f.name: torch.cat([getattr(a, f.name), getattr(b, f.name)])
                      for f in fields(a)})
