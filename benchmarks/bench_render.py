"""Surround-view renderer throughput on one core: python benchmarks/bench_render.py [FRAMES]

Renders FRAMES frames of a synthetic straight-road scene (24 agents, red lights) with the
six-camera rig at 128 x 352 and at 64 x 176 and prints, as JSON, frames per second per core
from this process's CPU time (a shared machine's other load does not count) with the split
between the ground pass and the cuboid pass, and, measured in the same run, reading the same
frames back from a stored views file (`momworld generate --cameras`): the ratio says what
storing the views saves the data loader.
"""

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from momworld.data.cameras import SurroundRenderer, nuscenes_like_rig
from momworld.data.cameras.faces import draw_cuboids
from momworld.data.cameras.store import StoredViews, views_to_bytes
from momworld.data.schema import EgoIndex
from momworld.data.synthetic import straight_road_scene


def render(scene, renderer, frames: int) -> tuple[dict, list[np.ndarray]]:
    renderer.render(scene, 0)  # warm-up
    ground_s = cuboid_s = 0.0
    out = []
    start = time.process_time()
    for step in range(frames):
        origin = scene.ego.states[step, [EgoIndex.X, EgoIndex.Y, EgoIndex.HEADING]]
        t0 = time.process_time()
        views = renderer._ground(scene, origin)
        t1 = time.process_time()
        corners, colours, emissive = renderer._cuboids(scene, step, origin)
        out.append(draw_cuboids(views, renderer.rig, corners, colours, emissive,
                                renderer.cfg.near, renderer.cfg.max_range))
        cuboid_s += time.process_time() - t1
        ground_s += t1 - t0
    total = time.process_time() - start
    return {"frames_per_cpu_second": round(frames / total, 2),
            "ground_cpu_ms_per_frame": round(1e3 * ground_s / frames, 2),
            "cuboids_cpu_ms_per_frame": round(1e3 * cuboid_s / frames, 2)}, out


def read_back(views: list[np.ndarray], rig) -> dict:
    steps = np.arange(len(views))
    data = views_to_bytes(steps, views, rig)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "views.npz"
        path.write_bytes(data)
        stored = StoredViews(path)
        start = time.process_time()
        for step in steps:
            got = stored.frame(int(step))
        total = time.process_time() - start
        assert np.array_equal(got, views[-1])
        stored.close()
    return {"stored_frames_per_cpu_second": round(len(views) / total, 2),
            "stored_kb_per_frame": round(len(data) / len(views) / 1024, 1)}


def run(frames: int) -> dict:
    scene = straight_road_scene(num_steps=max(frames, 2), num_agents=24, red_light=True, seed=1)
    out = {"frames": frames, "views_per_frame": 6}
    for h, w in ((128, 352), (64, 176)):
        rig = nuscenes_like_rig(h, w)
        row, views = render(scene, SurroundRenderer(rig), frames)
        row |= read_back(views, rig)
        row["stored_over_rendered"] = round(row["stored_frames_per_cpu_second"]
                                            / row["frames_per_cpu_second"], 1)
        row["checksum"] = int(np.asarray(views[0], np.int64).sum())
        out[f"{h}x{w}"] = row
    return out


if __name__ == "__main__":
    with threadpool_limits(1):
        print(json.dumps(run(int(sys.argv[1]) if len(sys.argv) > 1 else 100)))
