"""Shared synthetic fixtures (helpers in `scene_factories`, re-exported here)."""

from __future__ import annotations

from pathlib import Path

import pytest

from scene_factories import (  # noqa: F401  (re-exported for tests that import conftest)
    DATA_NETWORKS,
    SCENE_STEPS,
    SCENES_PER_NETWORK,
    synthetic_scene,
    synthetic_scenes,
    write_data_folder,
)


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory) -> Path:
    """A data folder of 8 synthetic scenes over 4 networks (read-only: copy before changing)."""
    return write_data_folder(tmp_path_factory.mktemp("data"), synthetic_scenes())
