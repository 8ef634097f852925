"""Surround-view renderer throughput on one core: python benchmarks/bench_render.py [FRAMES]

Renders FRAMES frames of a synthetic straight-road scene (24 agents, red lights) with the
six-camera 128 x 352 rig and prints frames per second per core, with the split between the
ground pass and the cuboid pass, as JSON.
"""

import json
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from momworld.data.cameras import SurroundRenderer, nuscenes_like_rig
from momworld.data.cameras.faces import draw_cuboids
from momworld.data.schema import EgoIndex
from momworld.data.synthetic import straight_road_scene


def run(frames: int) -> dict:
    scene = straight_road_scene(num_steps=max(frames, 2), num_agents=24, red_light=True, seed=1)
    renderer = SurroundRenderer(nuscenes_like_rig())
    renderer.render(scene, 0)  # warm-up
    ground_s = cuboid_s = 0.0
    start = time.perf_counter()
    for step in range(frames):
        origin = scene.ego.states[step, [EgoIndex.X, EgoIndex.Y, EgoIndex.HEADING]]
        t0 = time.perf_counter()
        views = renderer._ground(scene, origin)
        t1 = time.perf_counter()
        corners, colours, emissive = renderer._cuboids(scene, step, origin)
        draw_cuboids(views, renderer.rig, corners, colours, emissive, renderer.cfg.near,
                     renderer.cfg.max_range)
        cuboid_s += time.perf_counter() - t1
        ground_s += t1 - t0
    total = time.perf_counter() - start
    return {"frames": frames, "views_per_frame": 6, "image": [128, 352],
            "frames_per_second_per_core": round(frames / total, 2),
            "ground_ms_per_frame": round(1e3 * ground_s / frames, 2),
            "cuboids_ms_per_frame": round(1e3 * cuboid_s / frames, 2),
            "checksum": int(np.asarray(renderer.render(scene, 0), np.int64).sum())}


if __name__ == "__main__":
    with threadpool_limits(1):
        print(json.dumps(run(int(sys.argv[1]) if len(sys.argv) > 1 else 100)))
