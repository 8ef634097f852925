"""Per-step recording of a running libsumo simulation, and its conversion to a `Scene`.

Everything is read through subscriptions: the ego's own variables, a context subscription
around the ego for vehicles and one for persons (radius `agent_radius`), and each signal's
state string. Conversions (front bumper -> box centre and heading along the driven path, see
`kinematics`) happen once, on whole arrays, in `to_scene`. SUMO's clock at every logged step
goes into `metadata.extra["step_times"]`.
"""

from __future__ import annotations

import numpy as np

from momworld.data.sampling import STEP_TIMES_KEY
from momworld.data.schema import (AgentIndex, AgentType, AgentTracks, EgoIndex, EgoTrack,
                                  LightState, Scene, SceneMetadata)
from momworld.data.sumo.conversions import (agent_type_from_vclass, front_to_centre,
                                            light_states_from_string, sumo_angle_to_heading)
from momworld.data.sumo.kinematics import ego_motion, trailing_pose, trailing_pose_runs
from momworld.data.sumo.mapping import SumoMap
from momworld.data.sumo.routing import planned_route_elements, route_commands

__all__ = ["Recorder"]


def _agent_poses(rows: np.ndarray, step: np.ndarray, col: np.ndarray, info: np.ndarray,
                 keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Box centres (R, 2) and headings (R,) of agent rows sorted by (agent, step): vehicles
    and bicycles by Eq. (1) of `kinematics` on each run of consecutive steps (all at once),
    persons (who side-step on their stripes) from SUMO's own angle. keep: (R,) bool, only
    those rows' poses ((R', 2), (R',)); every row still makes the driven paths."""
    sumo_heading = sumo_angle_to_heading(rows[:, 4])
    centre = front_to_centre(rows[:, 2:4], sumo_heading, info[col, 0])
    heading = sumo_heading.copy()
    new_run = np.ones(len(rows), bool)
    new_run[1:] = (col[1:] != col[:-1]) | (step[1:] != step[:-1] + 1)
    body = info[col, 2].astype(np.int64) != int(AgentType.PEDESTRIAN)
    wanted = body if keep is None else body & keep
    if wanted.any():
        first = new_run[body] | np.r_[True, np.diff(np.flatnonzero(body)) != 1]
        subset = None if keep is None else np.flatnonzero(keep[body])
        centre[wanted], heading[wanted] = trailing_pose_runs(
            rows[body, 2:4], info[col[body], 0], sumo_heading[body], first, subset)
    return (centre, heading) if keep is None else (centre[keep], heading[keep])


class Recorder:
    """Collects one log. Call `subscribe()` once the ego is in the network, then `record()`
    before every simulation step (False: the log ends here), then `to_scene()`."""

    def __init__(self, sumo_map: SumoMap, agent_radius: float, ego_id: str) -> None:
        self.sumo_map, self.radius, self.ego_id = sumo_map, agent_radius, ego_id
        self.tls_ids = sorted({t for t in sumo_map.connector_tls if t})
        tls_of = np.array(sumo_map.connector_tls, dtype=object)
        self.tls_conns = [np.flatnonzero(tls_of == t) for t in self.tls_ids]  # each (C_k,)
        self.ego_rows: list[tuple] = []  # (x, y, angle, speed, lane, lane_pos)
        self.agent_rows: list[tuple] = []  # (step, col, x, y, angle, speed)
        self.columns: dict[str, int] = {}
        self.agent_info: list[tuple[float, float, int]] = []  # (length, width, type)
        self.lights: list[np.ndarray] = []
        self._last_lights: tuple[tuple, np.ndarray] | None = None  # (state strings, row)
        self.step_times: list[float] = []  # SUMO's clock at each logged step (s)
        self.ego_size = (5.0, 1.8)
        self.collisions = 0
        self.end_reason = "duration"

    def subscribe(self) -> None:
        import libsumo
        from libsumo import constants as tc

        agent_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED]
        libsumo.vehicle.subscribe(self.ego_id, agent_vars + [tc.VAR_LANE_ID,
                                                             tc.VAR_LANEPOSITION])
        libsumo.vehicle.subscribeContext(self.ego_id, tc.CMD_GET_VEHICLE_VARIABLE, self.radius,
                                         agent_vars)
        libsumo.vehicle.subscribeContext(self.ego_id, tc.CMD_GET_PERSON_VARIABLE, self.radius,
                                         agent_vars)
        for tls in self.tls_ids:
            libsumo.trafficlight.subscribe(tls, [tc.TL_RED_YELLOW_GREEN_STATE])
        self.ego_size = (libsumo.vehicle.getLength(self.ego_id),
                         libsumo.vehicle.getWidth(self.ego_id))

    def _column(self, agent_id: str) -> int:
        col = self.columns.get(agent_id)
        if col is None:
            import libsumo

            try:
                vclass, domain = libsumo.vehicle.getVehicleClass(agent_id), libsumo.vehicle
            except libsumo.TraCIException:  # not a vehicle: a person
                vclass, domain = "pedestrian", libsumo.person
            col = self.columns[agent_id] = len(self.columns)
            self.agent_info.append((domain.getLength(agent_id), domain.getWidth(agent_id),
                                    int(agent_type_from_vclass(vclass))))
        return col

    def record(self) -> bool:
        """Log the current step; False when the ego has left (arrived or teleporting)."""
        import libsumo
        from libsumo import constants as tc

        ego = libsumo.vehicle.getSubscriptionResults(self.ego_id)
        if not ego:
            self.end_reason = "arrived"
            return False
        if self.ego_id in libsumo.simulation.getStartingTeleportIDList():
            self.end_reason = "teleport"
            return False
        step = len(self.ego_rows)
        self.step_times.append(round(float(libsumo.simulation.getTime()), 6))
        pos = ego[tc.VAR_POSITION]
        self.ego_rows.append((pos[0], pos[1], ego[tc.VAR_ANGLE], ego[tc.VAR_SPEED],
                              ego[tc.VAR_LANE_ID], ego[tc.VAR_LANEPOSITION]))
        found = libsumo.vehicle.getContextSubscriptionResults(self.ego_id)  # vehicles + persons
        for agent_id, values in found.items():
            if agent_id == self.ego_id:
                continue
            p = values[tc.VAR_POSITION]
            self.agent_rows.append((step, self._column(agent_id), p[0], p[1],
                                    values[tc.VAR_ANGLE], values[tc.VAR_SPEED]))
        self.lights.append(self._light_row(libsumo.trafficlight.getAllSubscriptionResults()))
        if self.ego_id in libsumo.simulation.getCollidingVehiclesIDList():
            self.collisions += 1
        return True

    def _light_row(self, results: dict) -> np.ndarray:
        """(C,) int64 light state of every connector from the signals' state strings; the
        strings of the step before unchanged (most steps): a copy of that step's row."""
        key = tuple(results.get(tls, {}).get(32, "") for tls in self.tls_ids)
        if self._last_lights is not None and self._last_lights[0] == key:
            return self._last_lights[1].copy()
        row = self._light_row_of(results)
        self._last_lights = (key, row.copy())
        return row

    def _light_row_of(self, results: dict) -> np.ndarray:
        row = np.full(len(self.sumo_map.map.connectors), int(LightState.GREEN), np.int64)
        for tls, conns in zip(self.tls_ids, self.tls_conns):
            state = results.get(tls, {}).get(32, "")
            links = self.sumo_map.connector_link[conns]
            ok = links < len(state)
            row[conns[ok]] = light_states_from_string(state, links[ok])
        return row

    def _ego_track(self, dt: float) -> tuple[EgoTrack, np.ndarray]:
        rows = np.array([r[:4] for r in self.ego_rows], np.float64)  # (T, 4)
        sumo_heading = sumo_angle_to_heading(rows[:, 2])
        centre, heading = trailing_pose(rows[:, :2], self.ego_size[0], float(sumo_heading[0]))
        vel, acc, yaw_rate = ego_motion(centre, heading, rows[:, 3], dt)
        states = np.zeros((len(rows), len(EgoIndex)))
        states[:, EgoIndex.X], states[:, EgoIndex.Y] = centre[:, 0], centre[:, 1]
        states[:, EgoIndex.HEADING] = heading
        states[:, EgoIndex.VX:EgoIndex.VY + 1] = vel
        states[:, EgoIndex.AX:EgoIndex.AY + 1] = acc
        states[:, EgoIndex.YAW_RATE] = yaw_rate
        return EgoTrack(states, float(self.ego_size[0]), float(self.ego_size[1])), centre

    def _agent_tracks(self, num_steps: int, steps: np.ndarray | None = None) -> AgentTracks:
        """Agent rows -> box tracks of `num_steps` steps; steps: only these steps hold agents
        (their values as without it: the earlier rows still make the driven paths)."""
        count = len(self.columns)
        states = np.zeros((num_steps, count, len(AgentIndex)))
        valid = np.zeros((num_steps, count), bool)
        info = np.array(self.agent_info, np.float64).reshape(count, 3)  # (A, 3)
        if self.agent_rows:
            rows = np.array(self.agent_rows, np.float64)  # (R, 6)
            rows = rows[np.lexsort((rows[:, 0], rows[:, 1]))]  # by agent, then step
            step, col = rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64)
            keep = None if steps is None else np.isin(step, steps)
            centre, heading = _agent_poses(rows, step, col, info, keep)
            if keep is not None:
                rows, step, col = rows[keep], step[keep], col[keep]
            length, width = info[col, 0], info[col, 1]
            speed = rows[:, 5]
            packed = np.stack([centre[:, 0], centre[:, 1], heading, speed * np.cos(heading),
                               speed * np.sin(heading), length, width], -1)  # (R, 7)
            states[step, col] = packed
            valid[step, col] = True
        types = info[:, 2].astype(np.int64)
        return AgentTracks(states, valid, types, list(self.columns))

    def _route(self, planned_edges: list[str]) -> tuple[list[str], np.ndarray, np.ndarray]:
        """The planned route from the ego's edge at the first logged step on (planned edges
        only, never the lanes it drives later), and per step the index of the ego's element
        in it (-1: off the route) and its metres from that element's start."""
        seg, offset = self.sumo_map.segment_to_element, self.sumo_map.segment_offset
        lanes = [seg.get(r[4], "") for r in self.ego_rows]
        positions = np.array([r[5] + offset.get(r[4], 0.0) for r in self.ego_rows])
        first = lanes[0] if lanes else ""
        conns = self.sumo_map.map.connector_index
        if first in conns:  # starting inside a junction: from the connector's incoming edge
            first = self.sumo_map.map.connectors[conns[first]].incoming
        lane_of = self.sumo_map.map.lane_index
        first_edge = self.sumo_map.map.lanes[lane_of[first]].edge_id if first in lane_of else ""
        start = planned_edges.index(first_edge) if first_edge in planned_edges else 0
        route = planned_route_elements(planned_edges[start:], self.sumo_map, first)
        where = {r: j for j, r in enumerate(route)}
        step_element = np.array([where.get(ln, -1) for ln in lanes], np.int64)
        return route, step_element, positions

    def to_scene(self, request, dt: float, ego_edges: list[str]) -> Scene:
        """The log as a validated `Scene` (global frame, box centres, radians); ego_edges:
        the ego's planned edge sequence (its navigation route)."""
        ego, _ = self._ego_track(dt)
        num_steps = ego.num_steps
        route, step_element, positions = self._route(ego_edges)
        commands = route_commands(route, step_element, positions, self.sumo_map.map)
        agents = self._agent_tracks(num_steps)
        extra = {"warmup": request.warmup, "prefill": request.traffic.prefill,
                 "ego_route_edges": ego_edges,
                 "ego_collision_steps": self.collisions,
                 "end_reason": self.end_reason,
                 "density": request.traffic.density, STEP_TIMES_KEY: list(self.step_times),
                 **request.extra}
        metadata = SceneMetadata(request.scene_id, request.network, int(request.seed), dt,
                                 "sumo", extra)
        return Scene(metadata, ego, agents, self.sumo_map.map, np.stack(self.lights),
                     route, commands)
