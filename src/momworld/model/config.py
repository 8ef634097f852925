"""Model configuration: one frozen dataclass per component, nested into `ModelConfig`.

Every ablation row of the paper (Tables component_ablation, momentum_mechanism_ablation,
moflow_design_ablation) is a flag here. Flags change only the computation they name: all
sub-modules are always built (same parameters for the same seed), a flag only changes what the
forward pass does with them. Horizons (T, H, dt) live in `DataConfig`, not here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

__all__ = [
    "BackboneKind",
    "CameraConfig",
    "CandidateInteraction",
    "EncoderConfig",
    "EncoderKind",
    "FlowConditioning",
    "FlowConfig",
    "MemoryConfig",
    "ModelConfig",
    "Precision",
    "QueryLoss",
    "RefineConfig",
    "ScorerConfig",
    "WorldConfig",
]


class EncoderKind(str, Enum):
    """Scene encoder. VECTOR: ground-truth agents, map polylines and ego status. CAMERA:
    surround images through an image backbone, lifted to the scene queries (`CameraConfig`)."""

    VECTOR = "vector"
    CAMERA = "camera"


class BackboneKind(str, Enum):
    """Image backbone of the camera encoder (ResNet family, torchvision parameter names)."""

    RESNET18 = "resnet18"
    RESNET34 = "resnet34"


@dataclass(frozen=True)
class CameraConfig:
    """The camera encoder (`model.encoder.kind=camera`).

    backbone, width: ResNet depth and first-stage channels (64 = the ImageNet networks, whose
    weights `weights` may name: a local state-dict file, loaded at build time; "" = random).
    ray_depths: metres along each feature pixel's camera ray where the 3D positional encoding
    samples points (PETR-style). lifting_layers: query decoder layers over the image tokens.
    norm_eval: batch norms always use their stored statistics (as detection backbones with
    ImageNet weights do), so the encoder is one function in training and in eval mode (the
    stop-gradient future targets are computed in eval mode).
    detection_weight, map_weight: weights of the detection and online-map set losses in
    L_percep (Eq. total_loss); map_points: points of each predicted lane polyline.
    """

    backbone: BackboneKind = BackboneKind.RESNET34
    width: int = 64
    weights: str = ""
    norm_eval: bool = True
    ray_depths: tuple[float, ...] = (2.0, 5.0, 10.0, 20.0, 40.0)
    lifting_layers: int = 2
    detection_weight: float = 1.0
    map_weight: float = 1.0
    map_points: int = 10

    def __post_init__(self) -> None:
        if self.detection_weight < 0 or self.map_weight < 0:
            raise ValueError("model.encoder.camera.detection_weight and map_weight must be >= 0")
        if self.map_points < 2:
            raise ValueError("model.encoder.camera.map_points must be >= 2")
        if self.width < 8 or self.lifting_layers < 1 or not self.ray_depths:
            raise ValueError("model.encoder.camera.width must be >= 8, lifting_layers >= 1 and "
                             "ray_depths non-empty")
        if min(self.ray_depths) <= 0:
            raise ValueError("model.encoder.camera.ray_depths must be > 0")


class QueryLoss(str, Enum):
    """d_Q of Eq. app_future_loss.

    The target queries Q*_{t+k} come from the same encoder, whose learnable scene queries are
    fixed slots, so slot q of the prediction corresponds to slot q of the target: a per-query
    loss is well defined and no set matching is needed.
    SMOOTH_L1: mean smooth-L1 over slots and channels. COSINE: mean (1 - cosine) over slots.
    """

    SMOOTH_L1 = "smooth_l1"
    COSINE = "cosine"


class CandidateInteraction(str, Enum):
    """CandEnc of Algorithm 2. INDUCED: induced-set attention (O(N M D), fast for N = 16384);
    NONE: skip the interaction stage."""

    INDUCED = "induced"
    NONE = "none"


class Precision(str, Enum):
    """Matrix-product precision of the candidate decoder at inference (training is set by
    `train.precision`). FP32: exact (bitwise the plain forward). BF16: bfloat16 products
    (AMX / AVX-512-BF16 CPUs, GPUs); FP16: float16 (GPUs). Norms, softmax statistics, the
    residual stream and the score S stay fp32."""

    FP32 = "fp32"
    BF16 = "bf16"
    FP16 = "fp16"


class FlowConditioning(str, Enum):
    """Context of v_theta (Eq. flow_loss): p0, M_t, both or neither."""

    NONE = "none"
    P0 = "p0"
    MEMORY = "memory"
    BOTH = "both"


@dataclass(frozen=True)
class EncoderConfig:
    kind: EncoderKind = EncoderKind.VECTOR
    num_queries: int = 16  # Q learnable scene queries
    layers: int = 2  # token transformer layers
    camera: CameraConfig = field(default_factory=CameraConfig)  # used where kind=camera
    # the ego's place in its lane (signed lateral offset and heading error to the nearest
    # on-route lane centre line, read from the observation's own polylines) appended to the
    # ego status s_t that the encoder and the scorer see; vector encoder only (the camera
    # path has no map input). Off by default: checkpoints trained without it keep loading.
    lane_features: bool = False
    # where the route's next junction passage lies (first and last point of the nearest
    # on-route connector ahead, and its exit direction, from the observation's polylines)
    # appended after them; vector encoder only, off by default
    route_features: bool = False
    # the light of that connector (yellow, red: 1 or 0) after the route features, so that the
    # ego status itself says whether the junction passage ahead is closed; needs
    # route_features, off by default
    route_light: bool = False

    def __post_init__(self) -> None:
        if self.num_queries < 1 or self.layers < 0:
            raise ValueError("model.encoder.num_queries must be >= 1 and layers >= 0")
        if self.lane_features and self.kind != EncoderKind.VECTOR:
            raise ValueError("model.encoder.lane_features=true needs model.encoder.kind=vector "
                             "(the lane features are read from the map polylines)")
        if self.route_features and self.kind != EncoderKind.VECTOR:
            raise ValueError("model.encoder.route_features=true needs model.encoder.kind=vector "
                             "(the route features are read from the map polylines; preset sumo-6s "
                             "turns them on, sumo-6s-camera off)")
        if self.route_light and not self.route_features:
            raise ValueError("model.encoder.route_light=true needs "
                             "model.encoder.route_features=true (the light is that of the "
                             "route feature's connector)")


@dataclass(frozen=True)
class WorldConfig:
    """MoLWM (Section 3.2). `fwm`, `lwr`, `smd` are the component-table switches.

    fwm=False: no world model at all (base planner: candidates attend to Q_t alone).
    lwr=False: no latent rollout: z_k = z_0 and p_k = p_0 for every k (a static memory).
    smd=False: rollout without momentum dynamics: p_k = p_{k-1} (constant momentum),
               z_k = z_{k-1} + dt pi_p(p_k).
    The remaining flags are the MoLWM design rows (they act only where SMD runs).
    """

    fwm: bool = True
    lwr: bool = True
    smd: bool = True
    historical_variation: bool = True  # False: Pool(Q_t) - Pool(Q_{t-1}^in) replaced by 0
    smd_horizon_embedding: bool = True  # False: r_k^time replaced by 0 in f_gate
    learned_retention: bool = True  # False: rho_k fixed to persistence_init
    proposal: bool = True  # False: u_k = 0
    reset_gate: bool = True  # False: g_k = 0
    persistence_init: float = 0.9  # rho at initialisation (and the fixed value)
    # whether L_world's gradient reaches the scene encoder. True (the paper's joint objective):
    # the rollout the world terms score starts from Q_t itself. False: the world terms score a
    # second rollout from sg(Q_t), sg(Q_{t-1}^in), so they train MoLWM and its heads only; the
    # planning losses still reach the encoder through M_t. Without L_percep (the vector encoder)
    # nothing else anchors Q_t, and a joint L_world can shrink the scene queries towards
    # scene-independent, trivially predictable targets (they come from the same encoder)
    encoder_gradient: bool = True
    # True: pi_p's output layer starts at zero, so z_k = z_0 until the rollout learns to move
    # the state. With the default initialisation the LN-scaled momentum (|p_k| = sqrt(D))
    # moves z by a scene-independent drift far larger than z_0 over H steps, and the memory
    # tokens m_k = LN(z_k + ...) start out nearly the same for every scene
    latent_step_zero_init: bool = False
    query_loss: QueryLoss = QueryLoss.SMOOTH_L1
    future_weight: float = 1.0  # Eq. world_loss
    momentum_weight: float = 0.5
    aux_weight: float = 0.2

    def __post_init__(self) -> None:
        if not 0.0 < self.persistence_init < 1.0:
            raise ValueError("model.world.persistence_init must be in (0, 1), "
                             f"got {self.persistence_init}")
        if self.lwr and not self.fwm:
            raise ValueError("model.world.lwr=true needs model.world.fwm=true (the rollout only "
                             "feeds Future World Memory); set model.world.lwr=false too")
        if self.smd and not self.lwr:
            raise ValueError("model.world.smd=true needs model.world.lwr=true; "
                             "set model.world.smd=false too")


@dataclass(frozen=True)
class MemoryConfig:
    """FWM (Eqs. memory_token, world_memory)."""

    horizon_embedding: bool = True  # False: r_k^time replaced by 0 in the token MLP
    momentum_injection: bool = True  # False: p_k replaced by 0 in the token MLP
    temporal_aggregation: bool = True  # False: M_t = [m_1..m_H] without self-attention
    layers: int = 1


@dataclass(frozen=True)
class ScorerConfig:
    """Candidate planning (Algorithm 2) and its losses (PROTOCOLS.md section 4)."""

    num_candidates: int = 8192  # N, must equal the vocabulary's N
    decoder_layers: int = 3  # L
    interaction: CandidateInteraction = CandidateInteraction.INDUCED
    inducing_points: int = 32
    vocab_keep: float = 0.5  # vocabulary dropout keeps this share at train time
    imitation_sigma: float = 0.5
    imitation_interval: float = 0.5  # s between the waypoints used by the imitation target
    # weight of log pi_imi in the inference score S_i: 0.03 in Eq. app_candidate_score (NAVSIM,
    # ranked by PDMS); open-loop (L2-ranked) presets may lean on imitation instead
    imitation_weight: float = 0.03
    # tau of the imitation prior correction at inference: S_i - imitation_weight x tau x
    # max(0, log(N prior_i)), prior = the training split's mean imitation target
    # (`MomWorld.imitation_prior_excess`); 0: the paper's score
    prior_correction: float = 0.0
    # the other weights of S_i: log p of TLC, NC, DAC, DDC and the log of the progress mix
    # (7 TTC + 7 EP + 3 LK); the paper's 0.10, 0.10, 0.90, 0.20, 6.0 (inference only)
    score_weights: tuple[float, ...] = (0.10, 0.10, 0.90, 0.20, 6.0)
    # BCE weights in SubScore order: NC, DAC, TTC, EP, DDC, LK, TLC
    subscore_weights: tuple[float, ...] = (3.0, 3.0, 4.0, 2.0, 1.0, 2.0, 3.0)
    # inference only: the decoder's matrix-product precision, and candidates per chunk on CPU
    precision: Precision = Precision.FP32
    # with bf16 / fp16: each scene's top candidates by that score rescored in fp32, the plan
    # chosen among them (on CPU rounded up to a multiple of 256, >= 768); 0: no rescoring
    rescore_top: int = 768
    inference_chunk: int = 4096  # a multiple of 256, >= 768
    # each candidate's waypoints related to the observed scene (distance to the nearest lane
    # centre line and beyond its half width, to the route, heading alignment, box gap to the
    # agents at constant velocity, red connectors, speed over the limit:
    # `model.candidate_geometry`) and added to the heads' input; vector encoder only (read
    # from the map polylines and agents), off by default
    candidate_geometry: bool = False
    # the geometry's RED column also where the ego box's front edge (half a car length ahead
    # of the waypoint) is in the red connector, not only the waypoint: off by default, so runs
    # trained before it read the features they were trained on
    red_at_front: bool = False
    # a column beside each waypoint's agent clearance: the least clearance up to it (whether
    # the plan has run into an agent's box by then); off by default, as red_at_front
    clearance_min: bool = False
    # at inference, beside the vocabulary: trajectories along the route's centre line ahead at
    # a few speeds (`model.route_candidates`), built from the observation's polylines, scored
    # by the same heads; the plan may be one of them. Off by default; an inference setting
    route_candidates: bool = False
    # in training too: the route candidates join the imitation term's softmax, their target
    # from the expert future as the vocabulary's (no sub-score targets: the BCE terms stay on
    # the vocabulary rows). Needs route_candidates; off by default
    route_imitation: bool = False
    # the route candidates change lanes to the lane the route turns from, where the nearest
    # lane of the route's edge has no connector of the route (`route_path`): off-route
    # excursions (turns across lanes) fall, validation success rate +10.0 [+1.7, +20.0], but DS
    # -4.1 [-8.6, -0.2] (rf2, 3 seeds; more at-fault collisions). Off by default; an
    # inference setting. Needs route_candidates
    route_lane_change: bool = False

    def __post_init__(self) -> None:
        if self.inference_chunk < 768 or self.inference_chunk % 256:
            raise ValueError("model.scorer.inference_chunk must be a multiple of 256 and >= 768 "
                             "(where the fp32 chunks split the candidates as the unchunked "
                             f"kernels do), got {self.inference_chunk}")
        if self.num_candidates < 1 or self.decoder_layers < 1 or self.inducing_points < 1:
            raise ValueError("model.scorer.num_candidates, decoder_layers and inducing_points "
                             "must be >= 1")
        if self.red_at_front and not self.candidate_geometry:
            raise ValueError("model.scorer.red_at_front=true is a test of the candidate "
                             "geometry: set model.scorer.candidate_geometry=true, or "
                             "model.scorer.red_at_front=false with the geometry off")
        if self.clearance_min and not self.candidate_geometry:
            raise ValueError("model.scorer.clearance_min=true is a column of the candidate "
                             "geometry: set model.scorer.candidate_geometry=true, or "
                             "model.scorer.clearance_min=false with the geometry off")
        if self.route_imitation and not self.route_candidates:
            raise ValueError("model.scorer.route_imitation=true trains on the route candidates: "
                             "set model.scorer.route_candidates=true too")
        if self.route_lane_change and not self.route_candidates:
            raise ValueError("model.scorer.route_lane_change=true is a setting of the route "
                             "candidates: set model.scorer.route_candidates=true too")
        if self.rescore_top < 0:
            raise ValueError(f"model.scorer.rescore_top must be >= 0, got {self.rescore_top}")
        if not 0.0 < self.vocab_keep <= 1.0:
            raise ValueError(f"model.scorer.vocab_keep must be in (0, 1], got {self.vocab_keep}")
        if len(self.subscore_weights) != 7:
            raise ValueError("model.scorer.subscore_weights needs 7 values (NC, DAC, TTC, EP, "
                             f"DDC, LK, TLC), got {len(self.subscore_weights)}")
        if len(self.score_weights) != 5 or min(self.score_weights) < 0:
            raise ValueError("model.scorer.score_weights needs 5 values >= 0 (TLC, NC, DAC, DDC, "
                             f"progress), got {self.score_weights}")
        if self.prior_correction < 0:
            raise ValueError("model.scorer.prior_correction must be >= 0, got "
                             f"{self.prior_correction}")
        if self.imitation_weight < 0:
            raise ValueError("model.scorer.imitation_weight must be >= 0, got "
                             f"{self.imitation_weight}")
        if self.imitation_sigma <= 0 or self.imitation_interval <= 0:
            raise ValueError("model.scorer.imitation_sigma and imitation_interval must be > 0")


@dataclass(frozen=True)
class FlowConfig:
    """MoFlow / MGRF (Section 3.3). enabled=False: the refined plan is the base plan."""

    enabled: bool = True
    conditioning: FlowConditioning = FlowConditioning.BOTH
    euler_steps: int = 4  # J
    layers: int = 2
    pos_scale: float = 50.0  # s_pos of Eq. trajectory_state
    # training recipe, not the method: the vector field's learning rate is train.lr x lr_scale
    # (1 in the paper presets; short CPU runs may raise it so that v_theta learns in time)
    lr_scale: float = 1.0
    # initialisation, not the method: True starts v_theta's output layer at zero, so that the
    # flow starts as the identity (tau_hat = tau0) instead of proposals tens of metres away
    zero_init_output: bool = False

    def __post_init__(self) -> None:
        if self.euler_steps < 1 or self.layers < 1:
            raise ValueError("model.flow.euler_steps and model.flow.layers must be >= 1")
        if self.lr_scale <= 0:
            raise ValueError(f"model.flow.lr_scale must be > 0, got {self.lr_scale}")
        if self.pos_scale <= 0:
            raise ValueError(f"model.flow.pos_scale must be > 0, got {self.pos_scale}")


@dataclass(frozen=True)
class RefineConfig:
    """HARF (Eqs. bounded_residual, residual_fusion).

    enabled=False (the component table's "+MGRF" row, MGRF without HARF): the flow output
    enters through the learned global gate alone, tau~ = tau0 + sigma(b) (tau_hat - tau0)
    (heading difference wrapped), without the residual clip and the horizon factor.
    direct_replacement=True (the design table's "direct replacement" row): tau~ = tau_hat,
    no gate, no clip, no horizon factor.
    learned_gate=False: sigma(b) replaced by 1.
    gate_init: b at initialisation (the paper's -4: sigma(b) = 0.018, conservative corrections).
    gate_lr_scale: the learning rate of b is train.lr x gate_lr_scale (a training recipe field,
    1 in the paper presets). Adam moves a scalar by about its learning rate per step whatever
    its gradient, so b travels at most ~steps x lr: 0.1 in 500 steps at 2e-4, which leaves
    sigma(b) at its initial value in a short run.
    """

    enabled: bool = True
    direct_replacement: bool = False
    residual_clip: bool = True
    clip_delta: float = 2.0
    horizon_factor: bool = True
    learned_gate: bool = True
    gate_init: float = -4.0
    gate_lr_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.clip_delta <= 0:
            raise ValueError(f"model.refine.clip_delta must be > 0, got {self.clip_delta}")
        if self.gate_lr_scale <= 0:
            raise ValueError(f"model.refine.gate_lr_scale must be > 0, got {self.gate_lr_scale}")


@dataclass(frozen=True)
class ControlConfig:
    """How closed-loop driving (`momworld drive`) hands this model's plans to the loop's LQR
    tracker (`momworld.sim.controller`); nothing else reads it (an inference setting).

    compensation: rounds of `metrics.pdm.tracker.compensate_plans` on each plan before it is
    tracked: the reference is shifted against the lateral error the tracker would make, so
    that the ego drives the planned path (0: the plan as is). The tracker lags a change of
    curvature by up to ~1 m in a junction turn, and a 3.2 m lane leaves a 2.3 m wide car
    0.45 m a side.
    """

    compensation: int = 2

    def __post_init__(self) -> None:
        if self.compensation < 0:
            raise ValueError(f"model.control.compensation must be >= 0, got {self.compensation}")


@dataclass(frozen=True)
class ModelConfig:
    dim: int = 256  # D
    ffn: int = 1024
    heads: int = 8
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    scorer: ScorerConfig = field(default_factory=ScorerConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    control: ControlConfig = field(default_factory=ControlConfig)

    def __post_init__(self) -> None:
        if self.dim < 1 or self.ffn < 1 or self.heads < 1:
            raise ValueError("model.dim, model.ffn and model.heads must be >= 1")
        if self.dim % self.heads:
            raise ValueError(f"model.dim ({self.dim}) must be divisible by model.heads "
                             f"({self.heads})")
        if self.scorer.candidate_geometry and self.encoder.kind != EncoderKind.VECTOR:
            raise ValueError("model.scorer.candidate_geometry=true needs model.encoder.kind="
                             "vector (the geometry is read from the map polylines and agents; "
                             "preset sumo-6s turns it on, sumo-6s-camera off)")
        if self.scorer.route_candidates and self.encoder.kind != EncoderKind.VECTOR:
            raise ValueError("model.scorer.route_candidates=true needs model.encoder.kind=vector "
                             "(the route is read from the map polylines; preset sumo-6s turns "
                             "it on, sumo-6s-camera off)")
        if self.refine.enabled and not self.refine.direct_replacement and not self.flow.enabled:
            raise ValueError("model.refine.enabled=true needs model.flow.enabled=true (HARF fuses "
                             "the flow output); set model.refine.enabled=false too")
        needs_world = self.flow.enabled and self.flow.conditioning != FlowConditioning.NONE
        if needs_world and not self.world.fwm:
            raise ValueError(f"model.flow.conditioning={self.flow.conditioning.value} needs "
                             "model.world.fwm=true (p0 and M_t come from MoLWM); set "
                             "model.flow.conditioning=none")

    @property
    def uses_refinement(self) -> bool:
        return self.flow.enabled
