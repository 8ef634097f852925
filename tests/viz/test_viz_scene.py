"""`momworld viz scene`: a bird's-eye PNG in the ego frame."""

import numpy as np
import pytest
from typer.testing import CliRunner

from momworld.cli.main import UsageError, app
from momworld.data.manifest import Manifest, SceneEntry, write_manifest
from momworld.data.scene_io import save_scene
from momworld.data.synthetic import straight_road_scene
from momworld.viz.scene import render_scene


def _png_pixels(path):
    import matplotlib.image

    return matplotlib.image.imread(path)


def test_render_draws_something(tmp_path):
    scene = straight_road_scene(red_light=True)
    out = render_scene(scene, 2.0, tmp_path / "v.png", radius=40.0)
    pixels = _png_pixels(out)
    assert pixels.shape[0] > 200 and pixels.shape[2] >= 3
    assert (np.abs(pixels[..., 0] - pixels[..., 1]) > 0.3).any()  # coloured boxes and lights
    with pytest.raises(ValueError, match="outside the scene"):
        render_scene(scene, 999.0, tmp_path / "w.png")


def test_viz_cli(tmp_path):
    scene = straight_road_scene()
    data = save_scene(scene, tmp_path / "d" / "scenes" / "s.npz")
    import hashlib

    write_manifest(tmp_path / "d", Manifest(scenes=[SceneEntry(
        "s", "scenes/s.npz", "synthetic-straight", scene.num_steps,
        hashlib.sha256(data).hexdigest())]))
    runner = CliRunner()
    out = tmp_path / "scene.png"
    result = runner.invoke(app, ["viz", "scene", str(tmp_path / "d"), "--scene", "0", "--time",
                                 "1.5", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.is_file() and out.stat().st_size > 10_000
    result = runner.invoke(app, ["viz", "scene", str(tmp_path / "d"), "--scene", "nope"])
    assert isinstance(result.exception, UsageError) and "--scene nope" in str(result.exception)
