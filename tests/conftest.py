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


@pytest.fixture(scope="session")
def ray_local(tmp_path_factory):
    """A local Ray instance of 2 CPUs for the whole session (skips when Ray is not installed).
    Its workers import the test helpers (the tests folders are on their PYTHONPATH) and find
    `RAY_TEST_DIR`, a folder for the markers of tasks that kill their worker."""
    import os

    ray = pytest.importorskip("ray")
    here = Path(__file__).parent
    before = os.environ.get("PYTHONPATH")
    paths = [str(here), str(here / "sim"), str(here / "data"), *filter(None, [before])]
    os.environ["PYTHONPATH"] = os.pathsep.join(paths)
    os.environ["RAY_TEST_DIR"] = str(tmp_path_factory.mktemp("ray-markers"))
    try:
        for attempt in range(3):  # a loaded machine can miss Ray's 30 s start-up wait
            try:
                if not ray.is_initialized():
                    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
                break
            except Exception:  # noqa: BLE001  (Ray raises a bare Exception on that timeout)
                ray.shutdown()
                if attempt == 2:
                    raise
    finally:
        if before is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = before
    yield ray
    ray.shutdown()
