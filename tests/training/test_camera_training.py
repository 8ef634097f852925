"""Training the camera MomWorld on rendered views of a tiny world."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.data.cameras import CameraViews, nuscenes_like_rig
from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.data.synthetic import straight_road_scene
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.planner import MomWorld
from momworld.training.datamodule import MomWorldDataModule
from scene_factories import write_data_folder

CAMERA = ["model.encoder.kind=camera", "model.encoder.camera.backbone=resnet18",
          "model.encoder.camera.width=8", "model.encoder.camera.lifting_layers=1"]


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small convolutions: threads only contend
    yield
    torch.set_num_threads(threads)


def _world(folder, num_scenes: int = 2):
    scenes = [straight_road_scene(num_steps=60, num_agents=4, seed=s) for s in range(num_scenes)]
    for k, scene in enumerate(scenes):
        scene.metadata.scene_id = f"world-{k}"
    return write_data_folder(folder, scenes)


def _vocab(cfg) -> torch.Tensor:
    return arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                          cfg.data.waypoint_interval, seed=1)


def test_datamodule_batches_carry_views_for_the_camera_encoder(tmp_path):
    cfg = preset_config("tiny", [*CAMERA, "data.val_fraction=0"])
    module = MomWorldDataModule(_world(tmp_path / "d"), cfg, _vocab(cfg).numpy())
    module.setup()
    batch = next(iter(module.train_dataloader()))
    h, w = nuscenes_like_rig().image_size
    assert batch.inputs.current.images.shape == (cfg.train.batch_size, 6, 3, h, w)
    assert batch.inputs.history.cam_to_ego.shape == (cfg.train.batch_size, 6, 4, 4)
    vector = preset_config("tiny", ["data.val_fraction=0"])
    plain = MomWorldDataModule(tmp_path / "d", vector, _vocab(vector).numpy())
    plain.setup()
    assert not hasattr(next(iter(plain.train_dataloader())).inputs.current, "images")


@pytest.mark.slow
def test_camera_model_overfits_a_tiny_world(tmp_path):
    """A short run on four samples: the perception and planning losses both fall."""
    cfg = preset_config("tiny", CAMERA)
    dataset = MomWorldDataset(_world(tmp_path / "d", 1), cfg.data)
    views = CameraViews(dataset, nuscenes_like_rig(64, 128))
    picks = np.linspace(0, len(dataset) - 1, 4).astype(int)
    batch = views.attach(collate([dataset[int(i)] for i in picks]))
    torch.manual_seed(0)
    model = MomWorld(cfg, _vocab(cfg))
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    history = []
    for _ in range(30):
        total, terms = model.loss(batch, model(batch))
        opt.zero_grad()
        total.backward()
        opt.step()
        history.append((terms["percep"].item(), terms["plan"].item()))
    first, last = np.mean(history[:3], axis=0), np.mean(history[-3:], axis=0)
    assert last[0] < 0.6 * first[0], history
    assert last[1] < 0.8 * first[1], history


def test_camera_model_is_evaluated_on_rendered_inputs(tmp_path):
    from momworld.data.cameras.rig import write_rig
    from momworld.data.cameras.views import camera_views_for
    from momworld.training.baselines import ModelPlanner
    from momworld.training.evaluate import evaluate_planners

    cfg = preset_config("tiny", CAMERA)
    folder = _world(tmp_path / "d", 1)
    write_rig(folder, nuscenes_like_rig(32, 96))
    dataset = MomWorldDataset(folder, cfg.data)
    torch.manual_seed(0)
    model = MomWorld(cfg, _vocab(cfg))
    views = camera_views_for(dataset, cfg)
    assert views is not None and camera_views_for(dataset, preset_config("tiny")) is None
    planner = ModelPlanner("camera", model, views=views)
    batch = collate([dataset[0], dataset[3]])
    with torch.no_grad():
        expected = model(views.attach(batch)).refined_plan.double().numpy()
    np.testing.assert_array_equal(planner.plan(batch), expected)
    result = evaluate_planners([planner], dataset, batch_size=8, pdm=False, workers=1)
    assert result.methods[0].plans.shape == (len(dataset), cfg.data.num_waypoints, 3)


def test_perception_metrics_of_a_camera_model(tmp_path):
    from momworld.data.cameras.rig import write_rig
    from momworld.training.perception_eval import evaluate_perception, perception_markdown

    cfg = preset_config("tiny", CAMERA)
    folder = _world(tmp_path / "d", 1)
    write_rig(folder, nuscenes_like_rig(32, 96))
    dataset = MomWorldDataset(folder, cfg.data)
    torch.manual_seed(0)
    model = MomWorld(cfg, _vocab(cfg))
    metrics = evaluate_perception(model, dataset, CameraViews(dataset), batch_size=16)
    assert 0.0 <= metrics["detection mAP"] <= 1.0 and 0.0 <= metrics["map mAP"] <= 1.0
    assert "detection ap/0/2" in metrics and "map ap/1.5" in metrics
    assert "| detection mAP |" in perception_markdown(metrics)
