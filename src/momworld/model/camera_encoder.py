"""The camera scene encoder: surround images -> Scene Queries Q_t (B, Q, D).

Lifting (sparse queries, as SparseDrive / PETR do it):
1. Every view goes through the ResNet backbone (shared weights): (B V, C, h', w'), projected
   to D channels: one image token per feature pixel.
2. Each token gets a 3D positional encoding from its camera ray: the feature pixel's centre
   is back-projected with K^-1, points at the depths `camera.ray_depths` along the ray are
   moved into the ego frame with cam_to_ego, and an MLP embeds those K points (PETR's frustum
   encoding). Tokens of different views thus share one ego-frame geometry, and the encoder
   follows any rig (the calibration is an input, not a constant).
3. An ego-status token (velocity, acceleration, yaw rate, command) joins the image tokens.
4. Q learnable scene queries, each with a learnable bird's-eye anchor (x, y) whose embedding is
   added to it, cross-attend to the tokens through `lifting_layers` decoder layers (self-
   attention among queries, cross-attention, FFN) and are layer-normed: the same (B, Q, D)
   the vector encoder returns, so MoLWM, the scorer and MoFlow run unchanged.
L_percep: each scene query also predicts one agent box and one lane polyline around its anchor
(`detection`, `map_head`), trained by Hungarian-matched set losses against the observation's
agents and polylines.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from momworld.data.batch import Observation
from momworld.model.backbone import build_backbone, load_backbone_weights
from momworld.model.config import ModelConfig
from momworld.model.detection import DetectionHead, DetectionOutput, detection_loss
from momworld.model.encoder import EGO_FEATURES, POS_SCALE, SceneEncoder, ego_status_features, mlp
from momworld.model.map_head import MapHead, MapOutput, map_loss

__all__ = ["CameraSceneEncoder", "anchor_grid", "ray_points"]


def ray_points(intrinsics: torch.Tensor, cam_to_ego: torch.Tensor, feature_hw: tuple[int, int],
               image_hw: tuple[int, int], depths: torch.Tensor) -> torch.Tensor:
    """Ego-frame points along each feature pixel's ray.

    intrinsics (B, V, 3, 3), cam_to_ego (B, V, 4, 4), depths (K,) (camera z, metres)
    -> points (B, V, h', w', K, 3). Feature pixel (i, j) covers image pixels of stride
    (h / h', w / w'); its ray passes through that cell's centre."""
    (fh, fw), (h, w) = feature_hw, image_hw
    dtype, device = intrinsics.dtype, intrinsics.device
    v = (torch.arange(fh, dtype=dtype, device=device) + 0.5) * (h / fh)
    u = (torch.arange(fw, dtype=dtype, device=device) + 0.5) * (w / fw)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    pix = torch.stack([uu, vv, torch.ones_like(uu)], dim=-1)  # (h', w', 3)
    rays = torch.einsum("bvij,hwj->bvhwi", torch.linalg.inv(intrinsics), pix)  # z = 1
    rays = torch.einsum("bvij,bvhwj->bvhwi", cam_to_ego[..., :3, :3], rays)  # (B, V, h', w', 3)
    origin = cam_to_ego[..., :3, 3][:, :, None, None, None]  # (B, V, 1, 1, 1, 3)
    return origin + rays.unsqueeze(-2) * depths.view(-1, 1)  # (B, V, h', w', K, 3)


def anchor_grid(num_queries: int, radius: float = 40.0) -> torch.Tensor:
    """(Q, 2) initial bird's-eye anchors: a sunflower spiral over a disc of `radius` m
    around the ego, denser near it."""
    k = torch.arange(num_queries, dtype=torch.float32) + 0.5
    r = radius * torch.sqrt(k / num_queries)
    angle = k * math.pi * (3.0 - math.sqrt(5.0))
    return torch.stack([r * torch.cos(angle), r * torch.sin(angle)], dim=-1)


class CameraSceneEncoder(SceneEncoder):
    """CameraObservation (B,) -> Q_t (B, Q, D): backbone, ray encodings, query lifting."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        cam, d = cfg.encoder.camera, cfg.dim
        self.backbone = build_backbone(cam.backbone, cam.width, cam.norm_eval)
        if cam.weights:
            load_backbone_weights(self.backbone, cam.weights)
        self.feature_proj = nn.Conv2d(self.backbone.out_channels, d, 1)
        self.register_buffer("ray_depths", torch.tensor(cam.ray_depths, dtype=torch.float32),
                             persistent=False)
        self.ray_embed = mlp(3 * len(cam.ray_depths), d, d)
        self.ego_embed = mlp(EGO_FEATURES, d, d)
        self.queries = nn.Parameter(torch.randn(cfg.encoder.num_queries, d) * 0.02)
        self.anchors = nn.Parameter(anchor_grid(cfg.encoder.num_queries))  # (Q, 2) metres
        self.anchor_embed = mlp(2, d, d)
        self.layers = nn.ModuleList(
            nn.TransformerDecoderLayer(d, cfg.heads, cfg.ffn, dropout=0.0, batch_first=True,
                                       norm_first=True) for _ in range(cam.lifting_layers))
        self.norm = nn.LayerNorm(d)
        self.detection = DetectionHead(d)
        self.map_head = MapHead(d, cam.map_points)
        self.detection_weight, self.map_weight = cam.detection_weight, cam.map_weight

    def image_features(self, obs: Observation) -> torch.Tensor:
        """The backbone's features of every view projected to D, (B, V, h', w', D)."""
        images = getattr(obs, "images", None)
        if images is None:
            raise TypeError("model.encoder.kind=camera needs observations with images "
                            "(CameraObservation); the data has none: render them with the "
                            "camera rig or use model.encoder.kind=vector")
        b, v = images.shape[:2]
        feats = self.feature_proj(self.backbone(images.flatten(0, 1)))  # (B V, D, h', w')
        fh, fw = feats.shape[-2:]
        return feats.view(b, v, -1, fh, fw).permute(0, 1, 3, 4, 2)  # (B, V, h', w', D)

    def image_tokens(self, obs: Observation, feats: torch.Tensor | None = None) -> torch.Tensor:
        """Image tokens with their ray encodings, (B, V h' w', D); feats: `image_features`."""
        feats = self.image_features(obs) if feats is None else feats
        fh, fw = feats.shape[2:4]
        points = ray_points(obs.intrinsics.to(feats.dtype), obs.cam_to_ego.to(feats.dtype),
                            (fh, fw), tuple(obs.images.shape[-2:]), self.ray_depths)
        pos = self.ray_embed(points.flatten(-2) / POS_SCALE)  # (B, V, h', w', D)
        return (feats + pos).flatten(1, 3)  # (B, V h' w', D)

    def lift(self, obs: Observation, feats: torch.Tensor) -> torch.Tensor:
        """Image features (B, V, h', w', D) -> Q_t (B, Q, D): ray encodings, the ego token and
        the query decoder (the lifting)."""
        ego = self.ego_embed(ego_status_features(obs)).unsqueeze(1)  # (B, 1, D)
        memory = torch.cat([ego, self.image_tokens(obs, feats)], dim=1)  # (B, 1 + V h' w', D)
        anchor_pos = self.anchor_embed(self.anchors / POS_SCALE)  # (Q, D)
        queries = (self.queries + anchor_pos).unsqueeze(0).expand(memory.shape[0], -1, -1)
        for layer in self.layers:
            queries = layer(queries, memory)  # (B, Q, D)
        return self.norm(queries)

    def forward(self, obs: Observation) -> torch.Tensor:
        """obs: a CameraObservation with leading dims (B,) -> Q_t (B, Q, D)."""
        return self.lift(obs, self.image_features(obs))

    def detect(self, queries: torch.Tensor) -> DetectionOutput:
        """Q_t (B, Q, D) -> one box and class per query, around its anchor."""
        return self.detection(queries, self.anchors)

    def map(self, queries: torch.Tensor) -> MapOutput:
        """Q_t (B, Q, D) -> one lane polyline and presence logit per query."""
        return self.map_head(queries, self.anchors)

    def perception_terms(self, obs: Observation, queries: torch.Tensor) -> dict:
        """The detection (det_cls, det_box, det) and map (map_cls, map_pts, map) set losses
        against obs's agents and polylines (ego frame)."""
        terms = detection_loss(self.detect(queries), obs.agents, obs.agent_types, obs.agent_mask)
        terms.update(map_loss(self.map(queries), obs.map_points, obs.map_mask))
        return terms

    def perception_loss(self, obs: Observation, queries: torch.Tensor) -> torch.Tensor:
        """L_percep = detection_weight x det + map_weight x map."""
        terms = self.perception_terms(obs, queries)
        return self.detection_weight * terms["det"] + self.map_weight * terms["map"]
