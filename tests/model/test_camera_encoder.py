"""The camera encoder: ResNet backbone, ray encodings, query lifting, the full model on images."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest
import torch

from momworld.config import ConfigError, preset_config
from momworld.data.batch import Observation
from momworld.data.cameras import CameraObservation, nuscenes_like_rig, with_images
from momworld.model.backbone import BackboneWeightsError, build_backbone, load_backbone_weights
from momworld.model.camera_encoder import CameraSceneEncoder, ray_points
from momworld.model.config import BackboneKind
from momworld.model.encoder import build_encoder
from momworld.model.example_inputs import arc_vocabulary, example_batch
from momworld.model.planner import MomWorld

H, W = 64, 128  # small views: stride-32 features of 2 x 4
CAMERA = ("model.encoder.kind=camera", "model.encoder.camera.backbone=resnet18",
          "model.encoder.camera.width=8", "model.encoder.camera.lifting_layers=1")


def tiny_config(*overrides: str):
    return preset_config("tiny", overrides)


def tiny_vocab(cfg) -> torch.Tensor:
    return arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                          cfg.data.waypoint_interval, seed=1)


def _camera_obs(obs: Observation, seed: int = 0) -> CameraObservation:
    """Random views for an observation with leading dims (B,) or (B, H)."""
    lead = obs.lead_shape
    flat = obs.flatten() if len(lead) == 2 else obs
    rng = np.random.default_rng(seed)
    views = rng.integers(0, 256, (flat.lead_shape[0], 6, H, W, 3), dtype=np.uint8)
    cam = with_images(flat, views, nuscenes_like_rig(H, W))
    if len(lead) == 1:
        return cam
    return CameraObservation(**{f.name: getattr(cam, f.name).unflatten(0, lead)
                                for f in fields(cam)})


def _camera_batch(cfg, batch_size: int = 2):
    batch = example_batch(cfg.data, batch_size=batch_size, seed=0)
    inputs = replace(batch.inputs, current=_camera_obs(batch.inputs.current, 1),
                     history=_camera_obs(batch.inputs.history, 2))
    targets = replace(batch.targets,
                      future_observations=_camera_obs(batch.targets.future_observations, 3))
    return replace(batch, inputs=inputs, targets=targets)


def test_config_selects_the_camera_encoder():
    cfg = tiny_config(*CAMERA)
    assert isinstance(build_encoder(cfg.model), CameraSceneEncoder)
    assert cfg.model.encoder.camera.backbone == BackboneKind.RESNET18
    with pytest.raises(ConfigError, match="resnet18"):
        tiny_config("model.encoder.camera.backbone=vgg")


@pytest.mark.parametrize("kind, blocks", [(BackboneKind.RESNET18, 8), (BackboneKind.RESNET34, 16)])
def test_backbone_shapes_and_torchvision_names(kind, blocks):
    net = build_backbone(kind, width=8)
    out = net(torch.rand(2, 3, 128, 352))
    assert out.shape == (2, 64, 4, 11)
    names = net.state_dict()
    assert "layer1.0.conv1.weight" in names and "layer2.0.downsample.0.weight" in names
    assert sum(1 for k in names if k.endswith("conv2.weight")) == blocks
    # ResNet-34 at full width has torchvision's 21.3 M parameters less the 0.5 M classifier
    if kind == BackboneKind.RESNET34:
        full = sum(p.numel() for p in build_backbone(kind).parameters())
        assert full == 21_797_672 - 513_000


def test_imagenet_normalisation_and_norm_eval():
    net = build_backbone(BackboneKind.RESNET18, width=8)
    grey = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1).expand(1, 3, 8, 8)
    assert net.normalize(grey).abs().max() < 1e-6  # the ImageNet mean maps to 0
    net.train()
    assert net.training and not net.bn1.training  # batch norms keep their statistics
    images = torch.rand(2, 3, 64, 64)
    train_out = net(images)
    net.eval()
    assert torch.allclose(train_out, net(images))


def test_weights_load_from_a_local_file(tmp_path):
    source = build_backbone(BackboneKind.RESNET18, width=8)
    state = {f"module.{k}": v for k, v in source.state_dict().items()}
    state["fc.weight"] = torch.zeros(10, 64)  # a classifier is ignored
    path = tmp_path / "resnet.pt"
    torch.save({"state_dict": state}, path)
    cfg = tiny_config(*CAMERA, f"model.encoder.camera.weights={path}")
    encoder = CameraSceneEncoder(cfg.model)
    for k, v in source.state_dict().items():
        assert torch.equal(encoder.backbone.state_dict()[k], v), k
    torch.save(build_backbone(BackboneKind.RESNET34, width=8).state_dict(), path)
    with pytest.raises(BackboneWeightsError, match="does not fit"):
        load_backbone_weights(source, path)
    with pytest.raises(BackboneWeightsError, match="cannot read"):
        load_backbone_weights(source, tmp_path / "missing.pt")


def test_ray_points_project_back_to_their_cells():
    rig = nuscenes_like_rig(128, 352)
    k = torch.tensor(rig.intrinsics, dtype=torch.float64)[None]
    pose = torch.tensor(rig.cam_to_ego, dtype=torch.float64)[None]
    depths = torch.tensor([3.0, 30.0], dtype=torch.float64)
    points = ray_points(k, pose, (4, 11), (128, 352), depths)  # (1, 6, 4, 11, 2, 3)
    assert points.shape == (1, 6, 4, 11, 2, 3)
    for view in range(6):
        uv, depth = rig.project(points[0, view].reshape(-1, 3).numpy())
        np.testing.assert_allclose(depth[view].reshape(4, 11, 2), np.broadcast_to(
            [3.0, 30.0], (4, 11, 2)), atol=1e-9)
        cell = uv[view].reshape(4, 11, 2, 2)
        np.testing.assert_allclose(cell[2, 5, 1], [(5 + 0.5) * 32, (2 + 0.5) * 32], atol=1e-6)


def test_encoder_shapes_and_gradient_into_the_backbone():
    cfg = tiny_config(*CAMERA)
    torch.manual_seed(0)
    encoder = CameraSceneEncoder(cfg.model)
    obs = _camera_obs(example_batch(cfg.data, batch_size=2, seed=0).inputs.current)
    queries = encoder(obs)
    assert queries.shape == (2, cfg.model.encoder.num_queries, cfg.model.dim)
    terms = encoder.perception_terms(obs, queries)
    assert {"det_cls", "det_box", "map_cls", "map_pts"} <= set(terms)
    total = encoder.perception_loss(obs, queries)
    assert torch.isclose(total, terms["det"] + terms["map"])
    (total + (queries ** 2).mean()).backward()
    for name in ("backbone.conv1.weight", "backbone.layer4.1.conv2.weight",
                 "ray_embed.0.weight", "anchors"):
        grad = dict(encoder.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0 and torch.isfinite(grad).all(), name


def test_queries_depend_on_images_and_calibration():
    cfg = tiny_config(*CAMERA)
    torch.manual_seed(0)
    encoder = CameraSceneEncoder(cfg.model).eval()
    obs = _camera_obs(example_batch(cfg.data, batch_size=1, seed=0).inputs.current)
    base = encoder(obs)
    darker = replace(obs, images=obs.images * 0.5)
    turned = replace(obs, cam_to_ego=obs.cam_to_ego.roll(1, dims=1))  # views swapped round
    assert not torch.allclose(base, encoder(darker), atol=1e-5)
    assert not torch.allclose(base, encoder(turned), atol=1e-5)


def test_plain_observations_are_refused():
    cfg = tiny_config(*CAMERA)
    encoder = CameraSceneEncoder(cfg.model)
    with pytest.raises(TypeError, match="needs observations with images"):
        encoder(example_batch(cfg.data, batch_size=1, seed=0).inputs.current)


def test_full_model_trains_on_images():
    cfg = tiny_config(*CAMERA)
    torch.manual_seed(0)
    model = MomWorld(cfg, tiny_vocab(cfg))
    batch = _camera_batch(cfg)
    output = model(batch)
    assert output.scene_queries.shape == (2, cfg.model.encoder.num_queries, cfg.model.dim)
    total, terms = model.loss(batch, output)
    assert torch.isfinite(total) and terms["future"] > 0 and terms["percep"] > 0
    total.backward()
    assert model.encoder.backbone.conv1.weight.grad.abs().sum() > 0


def test_perception_loss_falls_when_fitting_one_batch():
    cfg = tiny_config(*CAMERA)
    torch.manual_seed(0)
    encoder = CameraSceneEncoder(cfg.model)
    obs = _camera_obs(example_batch(cfg.data, batch_size=2, seed=0).inputs.current)
    opt = torch.optim.Adam(encoder.parameters(), lr=5e-3)
    losses = []
    for _ in range(16):
        loss = encoder.perception_loss(obs, encoder(obs))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.6 * losses[0], losses


@pytest.mark.parametrize("name, base", [("navsim-camera", "navsim"),
                                        ("nuscenes-6s-camera", "nuscenes-6s")])
def test_camera_presets_change_only_the_encoder(name, base):
    from momworld.config import config_diff, preset_config

    camera, vector = preset_config(name), preset_config(base)
    assert camera.model.encoder.kind.value == "camera"
    assert camera.model.encoder.camera.backbone == BackboneKind.RESNET34
    assert camera.data == vector.data
    assert all(line.startswith("model.encoder.") for line in config_diff(camera, vector))


def test_sumo_camera_preset_drops_what_the_vectors_feed():
    """sumo-6s turns on route features, candidate geometry (with its red test at the ego's
    front) and route candidates, which are read from the map vectors: its camera variant turns
    them off, and the vector preset with a camera encoder says which preset to use."""
    from momworld.config import ConfigError, config_diff, preset_config

    camera, vector = preset_config("sumo-6s-camera"), preset_config("sumo-6s")
    assert camera.model.encoder.kind.value == "camera" and camera.data == vector.data
    assert not camera.model.encoder.route_features and not camera.model.scorer.candidate_geometry
    assert not camera.model.scorer.red_at_front and vector.model.scorer.red_at_front
    assert not camera.model.scorer.route_candidates and vector.model.scorer.route_candidates
    assert all(line.startswith(("model.encoder.", "model.scorer.candidate_geometry",
                                "model.scorer.red_at_front", "model.scorer.route_candidates"))
               for line in config_diff(camera, vector))
    with pytest.raises(ConfigError, match="sumo-6s-camera"):
        preset_config("sumo-6s", ["model.encoder.kind=camera"])
