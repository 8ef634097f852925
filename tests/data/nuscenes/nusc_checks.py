"""Round-trip checks shared by the fast (synthetic) and slow (SUMO) nuScenes tests.

Tolerances: the exported tables hold float64 JSON, so poses, boxes and sizes come back to 1e-6 m
/ 1e-6 rad; agent velocities are the devkit's centred differences of the keyframe boxes (checked
against that difference computed here, 1e-6 m/s); the ego's velocities are the gradient of its
keyframe positions over the keyframe times (1e-6 m/s) without CAN bus data, and the source's
own velocities, accelerations and yaw rates (1e-6) with it. Lanes: every converted centreline point
lies on the source centreline (1e-6 m), both ends match, and widths agree to 5 cm where the
source lane has parallel boundaries.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Point

from momworld.data.commands import endpoint_commands
from momworld.data.manifest import read_manifest
from momworld.data.nuscenes.export import token
from momworld.data.scene_io import load_scene
from momworld.data.schema import AgentIndex, EgoIndex, LightState


def pairs(source: Path, nusc_root: Path, converted: Path, version: str = "v1.0-mini"):
    """(nuScenes name, source scene, converted scene) for every converted scene."""
    tables = json.loads((nusc_root / version / "scene.json").read_text())
    origin = {s["name"]: s["description"].split()[-1] for s in tables}
    for entry in read_manifest(converted).scenes:
        src = load_scene(source / "scenes" / f"{origin[entry.scene_id]}.npz")
        yield entry.scene_id, src, load_scene(converted / entry.file)


def keyframes(scene) -> np.ndarray:
    return np.arange(0, scene.num_steps, max(1, round(0.5 / scene.dt)))


def check_ego(src, out) -> None:
    steps = keyframes(src)
    ref = src.ego.states[steps]  # (T, 8)
    np.testing.assert_allclose(out.ego.states[:, :2], ref[:, :2], atol=1e-6)
    dyaw = np.angle(np.exp(1j * (out.ego.states[:, EgoIndex.HEADING] - ref[:, EgoIndex.HEADING])))
    assert np.abs(dyaw).max() < 1e-6
    times = np.asarray(out.metadata.extra["step_times"])
    np.testing.assert_allclose(times, steps * src.dt, atol=1e-6)
    if out.metadata.extra["ego_dynamics"] == "can_bus":  # the source's own, moved and back
        np.testing.assert_allclose(out.ego.states[:, EgoIndex.VX:], ref[:, EgoIndex.VX:],
                                   atol=1e-6)
    else:
        assert out.metadata.extra["ego_dynamics"] == "finite_difference"
        np.testing.assert_allclose(out.ego.states[:, EgoIndex.VX: EgoIndex.VY + 1],
                                   np.gradient(ref[:, :2], times, axis=0), atol=1e-6)


def check_agents(name: str, src, out) -> None:
    steps = keyframes(src)
    times = steps * src.dt
    column = {agent_id: k for k, agent_id in enumerate(out.agents.ids)}
    for a, agent_id in enumerate(src.agents.ids):
        valid = src.agents.valid[steps, a]
        if not valid.any():
            continue
        k = column[token(name, "instance", agent_id)]
        assert out.agents.types[k] == src.agents.types[a]
        np.testing.assert_array_equal(out.agents.valid[:, k], valid)
        rows = np.flatnonzero(valid)
        got, ref = out.agents.states[rows, k], src.agents.states[steps[rows], a]
        for index in (AgentIndex.X, AgentIndex.Y, AgentIndex.LENGTH, AgentIndex.WIDTH):
            np.testing.assert_allclose(got[:, index], ref[:, index], atol=1e-6)
        dyaw = np.angle(np.exp(1j * (got[:, AgentIndex.HEADING] - ref[:, AgentIndex.HEADING])))
        assert np.abs(dyaw).max() < 1e-6
        check_velocity(got, ref, times[rows])


def check_velocity(got: np.ndarray, ref: np.ndarray, times: np.ndarray) -> None:
    """The devkit's box_velocity: centred over the neighbouring annotations, one-sided at the
    ends, NaN (stored 0) past 1.5 s (3 s centred); a single annotation has none."""
    for i in range(len(times)):
        first, last = max(i - 1, 0), min(i + 1, len(times) - 1)
        span = times[last] - times[first]
        limit = 3.0 if 0 < i < len(times) - 1 else 1.5
        if first == last or span > limit:
            expected = np.zeros(2)
        else:
            expected = (ref[last, :2] - ref[first, :2]) / span
        np.testing.assert_allclose(got[i, AgentIndex.VX: AgentIndex.VY + 1], expected, atol=1e-6)


def check_lanes(src, out) -> int:
    """Returns how many lanes and connectors were compared."""
    ways = {w.id: w for w in src.map.lanes + src.map.connectors}
    compared = 0
    for way in out.map.lanes + out.map.connectors:
        ref = ways[way.id]
        line = LineString(ref.centerline)
        assert max(line.distance(Point(p)) for p in way.centerline) < 1e-6
        np.testing.assert_allclose(way.centerline[[0, -1]], ref.centerline[[0, -1]], atol=1e-6)
        gap = np.linalg.norm(ref.left_boundary - ref.right_boundary, axis=1)
        if len(ref.centerline) == 2 and np.ptp(gap) < 1e-6:
            assert abs(way.width - ref.width) < 0.05
        compared += 1
    for connector in out.map.connectors:
        ref = ways[connector.id]
        assert (connector.incoming, connector.outgoing) == (ref.incoming, ref.outgoing)
    return compared


def check_commands_and_lights(out) -> None:
    ego = out.ego.states
    for t in range(len(ego)):
        end = min(t + 12, len(ego) - 1)
        if end == t:
            assert out.commands[t] == 1  # STRAIGHT: no future
            continue
        c, s = np.cos(ego[t, 2]), np.sin(ego[t, 2])
        d = ego[end, :2] - ego[t, :2]
        local = np.array([[c * d[0] + s * d[1], -s * d[0] + c * d[1]]])
        assert out.commands[t] == endpoint_commands(local[None])[0]
    assert (out.light_states == int(LightState.GREEN)).all()
    assert out.metadata.extra["traffic_lights"] == "unknown"
