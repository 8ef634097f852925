"""NAVSIM fixtures: synthetic scenes moved into a UTM-like frame (turned and shifted, so the
rear-axle and heading conventions are exercised), exported in the OpenScene layout
(session-wide, read-only: copy before breaking)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("pyogrio", reason="pyogrio is not installed (pip install momworld[navsim])")

from navsim_checks import install_fake_devkit, moved  # noqa: E402
from scene_factories import synthetic_scenes, write_data_folder  # noqa: E402

from momworld.data.navsim import export_navsim  # noqa: E402


@pytest.fixture(scope="session")
def navsim_source(tmp_path_factory) -> Path:
    """8 synthetic scenes (12 s at 10 Hz) on 4 networks, moved into a UTM-like frame."""
    scenes = [moved(s) for s in synthetic_scenes()]
    return write_data_folder(tmp_path_factory.mktemp("navsim-src"), scenes)


@pytest.fixture(scope="session")
def navsim_root(navsim_source, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("navsim-export") / "openscene"
    export_navsim(navsim_source, out)
    return out


@pytest.fixture
def navsim_copy(navsim_root, tmp_path) -> Path:
    return Path(shutil.copytree(navsim_root, tmp_path / "openscene"))


@pytest.fixture
def fake_devkit(monkeypatch):
    """navsim's Trajectory and nuPlan's TrajectorySampling importable (as stand-ins)."""
    install_fake_devkit(monkeypatch)
