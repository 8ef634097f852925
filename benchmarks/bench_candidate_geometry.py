"""Cost of the scorer's candidate geometry (`model.scorer.candidate_geometry`), with and without
`model.scorer.red_at_front` (the red-connector test of the ego box's front as well as of the
waypoint):

    python benchmarks/bench_candidate_geometry.py [--scenes 16] [--candidates 256] [--repeats 15]

The two settings run alternately in one process on the same observations (the demo preset's
sizes: 12 waypoints, its map and agent slots; as in the demo world's validation samples, 22 of
the 48 polyline slots used and 5 of them on the route), one torch thread; prints the median
CPU ms a call of each and the median of the per-round ratios, so that a busy machine slows both
alike.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from momworld.config import preset_config
from momworld.data.batch import MapAttrIndex
from momworld.model.candidate_geometry import candidate_geometry
from momworld.model.example_inputs import arc_vocabulary, example_observation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=16)
    parser.add_argument("--candidates", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = preset_config("sumo-6s").data
    obs = example_observation(data, (args.scenes,), torch.Generator().manual_seed(0))
    obs.map_mask[:] = False
    obs.map_mask[:, :22] = True
    obs.map_attrs[..., MapAttrIndex.ON_ROUTE] = 0.0
    obs.map_attrs[:, :5, MapAttrIndex.ON_ROUTE] = 1.0
    vocab = arc_vocabulary(args.candidates, data.num_waypoints, data.waypoint_interval, seed=0)
    interval = data.waypoint_interval
    times: dict[bool, list[float]] = {False: [], True: []}
    for front in (False, True):  # warm-up
        candidate_geometry(vocab, obs, interval, red_at_front=front)
    for k in range(args.repeats):
        for front in ((False, True) if k % 2 == 0 else (True, False)):
            cpu = time.process_time()
            candidate_geometry(vocab, obs, interval, red_at_front=front)
            times[front].append(time.process_time() - cpu)
    plain, front = np.array(times[False]), np.array(times[True])
    print(f"candidate geometry, {args.scenes} scenes x {args.candidates} candidates x "
          f"{data.num_waypoints} waypoints, 1 thread, median of {args.repeats} rounds:")
    print(f"  waypoint red test      {1e3 * np.median(plain):8.1f} ms CPU a call")
    print(f"  + ego front red test   {1e3 * np.median(front):8.1f} ms CPU a call")
    print(f"  ratio (same rounds)    {np.median(front / plain):8.2f}x")


if __name__ == "__main__":
    main()
