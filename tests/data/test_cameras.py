"""Camera rig projection (analytic) and the surround renderer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from momworld.data.cameras import CameraRig, RenderConfig, SurroundRenderer, nuscenes_like_rig
from momworld.data.cameras.faces import clip_near
from momworld.data.cameras.render import GROUND_COLOURS, ROAD
from momworld.data.schema import AgentIndex, AgentTracks, AgentType, LightState, Scene
from momworld.data.synthetic import straight_road_scene

H, W = 128, 352


@pytest.fixture(scope="module")
def rig() -> CameraRig:
    return nuscenes_like_rig(H, W)


def test_front_camera_projection_by_hand(rig):
    focal = (W / 2) / np.tan(np.radians(35.0))
    # CAM_FRONT sits at (0.5, 0, 1.6) looking along +x: a point 10 m ahead, 1 m to the right
    # (y = -1) and 0.5 m below the lens lands right of and below the image centre
    uv, depth = rig.project(np.array([[10.5, -1.0, 1.1]]))
    assert depth[0, 0] == pytest.approx(10.0)
    assert uv[0, 0] == pytest.approx([W / 2 + focal * 0.1, H / 2 + focal * 0.05])
    assert depth[3, 0] < 0  # behind CAM_BACK


@pytest.mark.parametrize("view", range(6))
def test_point_on_each_optical_axis(rig, view):
    pose, k = rig.cam_to_ego[view], rig.intrinsics[view]
    right, down, forward = pose[:3, 0], pose[:3, 1], pose[:3, 2]
    point = pose[:3, 3] + 8.0 * forward + 2.0 * right - 1.0 * down  # 2 m right, 1 m up
    uv, depth = rig.project(point[None])
    assert depth[view, 0] == pytest.approx(8.0)
    assert uv[view, 0] == pytest.approx([k[0, 2] + k[0, 0] * 2.0 / 8.0,
                                         k[1, 2] - k[1, 1] * 1.0 / 8.0])
    # the point sits 8 m along the axis: the opposite camera has it behind
    yaws = [np.arctan2(c.cam_to_ego[1, 2], c.cam_to_ego[0, 2]) for c in rig.cameras]
    gaps = [abs(np.angle(np.exp(1j * (y - yaws[view])))) for y in yaws]
    assert depth[int(np.argmax(gaps)), 0] < 0


def test_rig_round_trips_as_json(rig):
    again = CameraRig.from_dict(json.loads(json.dumps(rig.to_dict())))
    assert again.names == rig.names
    np.testing.assert_allclose(again.intrinsics, rig.intrinsics)
    np.testing.assert_allclose(again.cam_to_ego, rig.cam_to_ego)
    with pytest.raises(ValueError, match="missing or bad field"):
        CameraRig.from_dict({"cameras": [{"name": "x"}]})


def test_clip_near_keeps_the_front_part():
    square = np.array([[-1, 0, -1.0], [1, 0, -1.0], [1, 0, 3.0], [-1, 0, 3.0]])
    clipped = clip_near(square, 1.0)
    assert clipped[:, 2].min() == pytest.approx(1.0)
    assert len(clipped) == 4 and (clipped[:, 2] >= 1.0 - 1e-12).all()
    assert len(clip_near(square, 5.0)) == 0


def _scene_with_agent(xy: tuple[float, float] | None, light: LightState = LightState.GREEN,
                      ego_shift: float = 0.0) -> Scene:
    base = straight_road_scene(num_steps=5, num_agents=1)
    states = np.zeros((5, 1, len(AgentIndex)))
    if xy is not None:
        states[:, 0, AgentIndex.X], states[:, 0, AgentIndex.Y] = xy
        states[:, 0, AgentIndex.LENGTH], states[:, 0, AgentIndex.WIDTH] = 4.5, 1.8
    base.agents = AgentTracks(states, np.full((5, 1), xy is not None),
                              np.array([AgentType.VEHICLE]), ["car"])
    base.ego.states[:, 0] += ego_shift
    base.light_states[:] = int(light)
    return base


def test_render_is_deterministic(rig):
    scene = straight_road_scene(num_steps=20, num_agents=8, seed=3)
    first = SurroundRenderer(rig).render(scene, 7)
    again = SurroundRenderer(rig).render(scene, 7)
    assert first.shape == (6, H, W, 3) and first.dtype == np.uint8
    assert first.tobytes() == again.tobytes()


def test_road_below_the_horizon_sky_above(rig):
    views = SurroundRenderer(rig).render(_scene_with_agent(None), 0)
    front = views[0]
    assert (front[H - 2, W // 2] == GROUND_COLOURS[ROAD]).all()  # the ego's lane, near
    assert front[2, W // 2, 2] > 150  # blue sky at the top


@pytest.mark.parametrize("view", range(6))
def test_object_in_front_of_a_camera_shows_only_there(rig, view):
    pose = rig.cam_to_ego[view]
    forward = pose[:2, 2] / np.linalg.norm(pose[:2, 2])
    xy = tuple(pose[:2, 3] + 15.0 * forward)
    renderer = SurroundRenderer(rig)
    empty = renderer.render(_scene_with_agent(None), 0)
    with_car = renderer.render(_scene_with_agent(xy), 0)
    changed = (empty != with_car).any(axis=(1, 2, 3))  # (V,)
    assert changed[view]
    # the car (1.6 m tall, the lens at 1.6 m) fills the rows just below the horizon
    centre = with_car[view, H // 2 + 2: H // 2 + 14, W // 2 - 8: W // 2 + 8].reshape(-1, 3)
    assert (centre[:, 2] > centre[:, 0] + 40).all()  # vehicle blue
    yaws = np.arctan2(rig.cam_to_ego[:, 1, 2], rig.cam_to_ego[:, 0, 2])
    opposite = int(np.argmax(np.abs(np.angle(np.exp(1j * (yaws - yaws[view]))))))
    assert not changed[opposite]


@pytest.mark.parametrize("light, channel", [(LightState.RED, 0), (LightState.GREEN, 1)])
def test_signal_heads_take_the_light_colour(rig, light, channel):
    # the junction of the straight road starts at x = 150: the ego 30 m before it
    scene = _scene_with_agent(None, light, ego_shift=120.0)
    scene.light_states[0, 0] = int(LightState.RED if light == LightState.GREEN
                                   else LightState.GREEN)  # later steps keep it signalised
    front = SurroundRenderer(rig).render(scene, 1)[0].astype(int)
    other = 1 - channel
    lit = (front[..., channel] > 180) & (front[..., other] < 90) & (front[..., 2] < 90)
    assert lit.sum() >= 4
    assert lit[: H // 2].sum() == lit.sum()  # heads hang above the horizon


def test_far_ground_is_sky(rig):
    near_only = SurroundRenderer(rig, RenderConfig(max_range=5.0))
    views = near_only.render(_scene_with_agent(None), 0)
    full = SurroundRenderer(rig).render(_scene_with_agent(None), 0)
    row = H // 2 + 20  # ground about 20 m ahead
    assert (views[0, row] != full[0, row]).any()


def test_viz_scene_cameras_shows_six_views(tmp_path):
    from typer.testing import CliRunner

    from momworld.cli.main import app
    from scene_factories import write_data_folder

    write_data_folder(tmp_path / "d", [straight_road_scene(num_steps=30, seed=2)])
    plain, wide = tmp_path / "bev.png", tmp_path / "cams.png"
    runner = CliRunner()
    for out, extra in ((plain, []), (wide, ["--cameras"])):
        result = runner.invoke(app, ["viz", "scene", str(tmp_path / "d"), "--time", "1.0",
                                     "--out", str(out), *extra])
        assert result.exit_code == 0, result.output
    import matplotlib.image

    bev, cams = matplotlib.image.imread(plain), matplotlib.image.imread(wide)
    assert cams.shape[1] > 2 * bev.shape[1]  # the views sit next to the bird's-eye view
    sky = (cams[..., 2] > 0.7) & (cams[..., 0] < 0.6)  # rendered sky only in the camera views
    assert sky[:, cams.shape[1] // 2:].sum() > 1000


def test_camera_views_follow_the_dataset_frames(tmp_path):
    import torch

    from momworld.config import preset_config
    from momworld.data.cameras.views import CameraViews
    from momworld.data.collate import collate
    from momworld.data.dataset import MomWorldDataset
    from momworld.model.example_inputs import arc_vocabulary
    from momworld.model.planner import MomWorld
    from scene_factories import write_data_folder

    cfg = preset_config("tiny", ["model.encoder.kind=camera", "model.encoder.camera.width=8",
                                 "model.encoder.camera.backbone=resnet18"])
    scenes = [straight_road_scene(num_steps=60, num_agents=5, seed=s) for s in (4, 5)]
    for k, scene in enumerate(scenes):
        scene.metadata.scene_id = f"cam-{k}"
    dataset = MomWorldDataset(write_data_folder(tmp_path / "d", scenes), cfg.data)
    small = nuscenes_like_rig(64, 128)
    views = CameraViews(dataset, small)
    batch = views.attach(collate([dataset[0], dataset[len(dataset) - 1]]))
    h = cfg.data.rollout_steps
    assert batch.inputs.current.images.shape == (2, 6, 3, 64, 128)
    assert batch.targets.future_observations.images.shape == (2, h, 6, 3, 64, 128)
    scene_index, t = dataset.sample_key(len(dataset) - 1)
    expected = SurroundRenderer(small).render(dataset.scene(scene_index), t)
    got = (batch.inputs.current.images[1].permute(0, 2, 3, 1) * 255).round().to(torch.uint8)
    assert np.array_equal(got.numpy(), expected)
    torch.manual_seed(0)
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed=1)
    model = MomWorld(cfg, vocab)
    total, terms = model.loss(batch, model(batch))
    assert torch.isfinite(total) and terms["percep"] > 0


def test_a_data_folder_carries_its_rig(tmp_path):
    from momworld.data.cameras import CameraViews
    from momworld.data.cameras.rig import RIG_FILE, folder_rig, write_rig
    from momworld.data.dataset import MomWorldDataset
    from momworld.config import preset_config
    from scene_factories import write_data_folder

    folder = write_data_folder(tmp_path / "d", [straight_road_scene(num_steps=40, seed=1)])
    assert folder_rig(folder).image_size == (H, W)  # no file: the default rig
    write_rig(folder, nuscenes_like_rig(32, 96))
    dataset = MomWorldDataset(folder, preset_config("tiny").data)
    views = CameraViews(dataset)
    assert views.rig.image_size == (32, 96) and views.frame(0, 0).shape == (6, 32, 96, 3)
    (folder / RIG_FILE).write_text("{")
    with pytest.raises(ValueError, match="not a camera rig"):
        folder_rig(folder)
