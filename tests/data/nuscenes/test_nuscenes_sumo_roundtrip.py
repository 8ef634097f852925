"""A generated SUMO world (curved connectors, real traffic) through the nuScenes layout and back.

Besides the exact checks of `nusc_checks`: the devkit's velocities (differences over +-0.5 s)
stay near SUMO's own 10 Hz velocities, median error under 0.3 m/s for the ego and the agents."""

from __future__ import annotations

import numpy as np
import pytest
from nusc_checks import check_agents, check_commands_and_lights, check_ego, check_lanes, pairs

from momworld.data.nuscenes import ConvertConfig, convert, export_nuscenes
from momworld.data.schema import AgentIndex, EgoIndex
from momworld.data.sumo.generate import GenerateConfig, generate


@pytest.mark.slow
def test_sumo_world_round_trip(tmp_path):
    source, root, out = tmp_path / "world", tmp_path / "nuscenes", tmp_path / "converted"
    generate(GenerateConfig(out=source, scenes=3, seconds=20.0, networks=2,
                            kinds=("grid", "spider"), workers=2, warmup=10.0, seed=5))
    export_nuscenes(source, root, version="v1.0-mini")
    assert convert(ConvertConfig(root, "v1.0-mini", out, workers=2)).scenes == 3
    ego_err, agent_err, lanes = [], [], 0
    for name, src, conv in pairs(source, root, out):
        check_ego(src, conv)
        check_agents(name, src, conv)
        lanes += check_lanes(src, conv)
        check_commands_and_lights(conv)
        steps = np.arange(0, src.num_steps, 5)
        ego_err.append(np.linalg.norm(conv.ego.states[1:-1, EgoIndex.VX: EgoIndex.VY + 1]
                                      - src.ego.states[steps[1:-1], EgoIndex.VX:EgoIndex.VY + 1],
                                      axis=1))
        inner = conv.agents.valid.copy()
        inner[1:-1] &= conv.agents.valid[:-2] & conv.agents.valid[2:]
        inner[[0, -1]] = False
        column = {a: k for k, a in enumerate(conv.agents.ids)}
        from momworld.data.nuscenes.export import token

        for a, agent_id in enumerate(src.agents.ids):
            k = column.get(token(name, "instance", agent_id))
            if k is None:
                continue
            rows = np.flatnonzero(inner[:, k])
            diff = (conv.agents.states[rows, k, AgentIndex.VX: AgentIndex.VY + 1]
                    - src.agents.states[steps[rows], a, AgentIndex.VX: AgentIndex.VY + 1])
            agent_err.append(np.linalg.norm(diff, axis=1))
    assert lanes > 20
    assert np.median(np.concatenate(ego_err)) < 0.3
    assert np.median(np.concatenate(agent_err)) < 0.3
