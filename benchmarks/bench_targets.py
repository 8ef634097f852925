"""Target-cache throughput: PDM sub-scores of a vocabulary per training sample, the current path
against the previous one, measured in the same run on the same samples (interleaved per sample,
process CPU time and wall time). One JSON line.

    python benchmarks/bench_targets.py --data DATA --vocab VOCAB.npy --samples 64

current: `target_build.pdm_subscores` (the scene's map geometry built once in the world frame
and moved rigidly per step; PDM-Closed's proposals simulated and scored in the vocabulary's
batch; NC's and TTC's collision pairs of a few hundred candidates swept over all steps at
once). previous: the map rebuilt in the ego frame per (scene, t) (`shared_map=False`),
PDM-Closed scored in its own batch first and the collision pairs swept as before (step by
step, every window pair gathered: `collision.FAST_SWEEP = False`; every map point query asked
of shapely: `mapquery.GRID_PREFILTER = False`). The sub-scores of both must be identical
(checked).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from threadpoolctl import threadpool_limits

from momworld.config import preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.data.target_build import pdm_subscores
from momworld.data.target_cache import TARGET_CONVENTION
from momworld.metrics.pdm import collision, mapquery
from momworld.metrics.pdm import scene as pdm_scene_module
from momworld.metrics.pdm.closed import closed_reference
from momworld.metrics.pdm.scene import build_pdm_scene
from momworld.metrics.pdm.scorer import score_plans


def previous_subscores(scene, t: int, vocab: np.ndarray, interval: float) -> np.ndarray:
    """The sub-scores as computed before: map per (scene, t), PDM-Closed in its own batch, the
    collision pairs swept as before (step by step, every window pair gathered)."""
    collision.FAST_SWEEP = mapquery.GRID_PREFILTER = False
    try:
        pscene = build_pdm_scene(scene, t, shared_map=False)
        closed_reference(pscene, TARGET_CONVENTION)
        return np.asarray(score_plans(pscene, vocab, interval,
                                      convention=TARGET_CONVENTION).subscores())
    finally:
        collision.FAST_SWEEP = mapquery.GRID_PREFILTER = True


def _timed(fn, *args):
    cpu, wall = time.process_time(), time.perf_counter()
    out = fn(*args)
    return out, time.process_time() - cpu, time.perf_counter() - wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--vocab", required=True)
    ap.add_argument("--preset", default="sumo-6s")
    ap.add_argument("--samples", type=int, default=64, help="training samples, in dataset order")
    args = ap.parse_args()
    threadpool_limits(1)  # as a `momworld targets` worker
    cfg = preset_config(args.preset)
    dataset = MomWorldDataset(args.data, cfg.data, "train")
    vocab = np.load(args.vocab)
    interval = cfg.data.waypoint_interval
    keys = [dataset.sample_key(i) for i in range(min(args.samples, len(dataset)))]
    for si in {si for si, _ in keys}:
        dataset.scene(si)  # scene files read before timing
    pdm_scene_module._WORLD_MAPS.clear()
    previous_subscores(dataset.scene(keys[0][0]), keys[0][1], vocab, interval)  # imports, caches
    pdm_scene_module._WORLD_MAPS.clear()
    cpu = {"current": 0.0, "previous": 0.0}
    wall = dict(cpu)
    identical = True
    for si, t in keys:
        scene = dataset.scene(si)
        new, c_new, w_new = _timed(pdm_subscores, scene, t, vocab, interval)
        old, c_old, w_old = _timed(previous_subscores, scene, t, vocab, interval)
        identical &= bool(np.array_equal(new, old))
        cpu["current"] += c_new
        cpu["previous"] += c_old
        wall["current"] += w_new
        wall["previous"] += w_old
    n = len(keys)
    print(json.dumps({
        "samples": n, "scenes": len({si for si, _ in keys}), "candidates": int(len(vocab)),
        "convention": TARGET_CONVENTION,
        "cpu_samples_per_second": {k: round(n / v, 2) for k, v in cpu.items()},
        "wall_samples_per_second": {k: round(n / v, 2) for k, v in wall.items()},
        "speedup_cpu": round(cpu["previous"] / cpu["current"], 2),
        "speedup_wall": round(wall["previous"] / wall["current"], 2),
        "subscores_identical": identical,
    }))


if __name__ == "__main__":
    main()
