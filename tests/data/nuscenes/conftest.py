"""nuScenes fixtures: a synthetic data folder exported in the nuScenes layout (session-wide,
read-only: copy it before breaking it) and the helpers the tests share."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("nuscenes", reason="nuscenes-devkit is not installed (see README: "
                    "pip install --no-deps nuscenes-devkit)")

from scene_factories import synthetic_scenes, write_data_folder  # noqa: E402

from momworld.data.nuscenes import export_nuscenes  # noqa: E402


@pytest.fixture(scope="session")
def nusc_source(tmp_path_factory) -> Path:
    """8 synthetic scenes on 4 networks (10 Hz)."""
    return write_data_folder(tmp_path_factory.mktemp("nusc-src"), synthetic_scenes())


@pytest.fixture(scope="session")
def nusc_root(nusc_source, tmp_path_factory) -> Path:
    """`nusc_source` exported as a v1.0-mini nuScenes folder."""
    out = tmp_path_factory.mktemp("nusc-export") / "nuscenes"
    export_nuscenes(nusc_source, out, version="v1.0-mini")
    return out


@pytest.fixture
def nusc_copy(nusc_root, tmp_path) -> Path:
    """A writable copy of the exported folder."""
    return Path(shutil.copytree(nusc_root, tmp_path / "nuscenes"))
