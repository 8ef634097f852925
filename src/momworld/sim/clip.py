"""Animated bird's-eye clips of a drive (GIF, matplotlib's animation with the Pillow writer).

The map is drawn once in the global frame (lane and junction polygons, connector centrelines
coloured by their signal each frame); per frame the agents' boxes, the ego's box, its driven
trail and the planner's latest plan are redrawn and the view follows the ego. A clip shows the
last `seconds` of the drive (where a drive goes wrong, it ends), `fps` frames per simulated
second.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from momworld.data.geometry import box_corners
from momworld.data.schema import AgentIndex, EgoIndex, LightState
from momworld.sim.drive_log import DriveLog

__all__ = ["render_drive_clip"]

_LIGHT = {int(LightState.GREEN): "#2ca02c", int(LightState.YELLOW): "#ffbf00",
          int(LightState.RED): "#d62728"}


def _near(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    return bool(((points >= lo) & (points <= hi)).all(-1).any())


def _draw_map(ax, log: DriveLog, lo: np.ndarray, hi: np.ndarray):
    """The map within the box lo..hi (2,) each; returns the connector lines (coloured by
    their signal per frame) and their columns in `light_states`."""
    from matplotlib.collections import LineCollection, PolyCollection

    m = log.scene.map
    route = set(log.scene.route)
    shown = [x for x in list(m.lanes) + list(m.connectors) if _near(x.centerline, lo, hi)]
    polys = [np.concatenate([x.left_boundary, x.right_boundary[::-1]]) for x in shown]
    colours = ["#cfe3f5" if x.id in route else "#e6e6e6" for x in shown]
    junctions = [j.polygon for j in m.junctions if _near(j.polygon, lo, hi)]
    ax.add_collection(PolyCollection(polys + junctions, edgecolors="none", zorder=0,
                                     facecolors=colours + ["#e6e6e6"] * len(junctions)))
    ax.add_collection(LineCollection([x.centerline for x in m.lanes
                                      if _near(x.centerline, lo, hi)], colors="#bdbdbd",
                                     linewidths=0.4, linestyles=":", zorder=1))
    columns = [k for k, c in enumerate(m.connectors) if _near(c.centerline, lo, hi)]
    lights = LineCollection([m.connectors[k].centerline for k in columns], linewidths=0.8,
                            zorder=2)
    ax.add_collection(lights)
    return lights, np.asarray(columns, np.int64)


def _agent_boxes(log: DriveLog, step: int) -> list[np.ndarray]:
    a = log.scene.agents
    s = a.states[step, a.valid[step]]  # (A', 7)
    if not len(s):
        return []
    return list(box_corners(s[:, AgentIndex.X], s[:, AgentIndex.Y], s[:, AgentIndex.HEADING],
                            s[:, AgentIndex.LENGTH], s[:, AgentIndex.WIDTH]))


def _plan_at(log: DriveLog, step: int) -> np.ndarray:
    """(T, 2) global xy of the latest plan made at or before `step` (empty when none)."""
    plans = log.extra.get("plans_xy")
    if plans is None or not len(log.planner_times):
        return np.zeros((0, 2))
    k = int(np.searchsorted(log.planner_times, step * log.scene.dt + 1e-9)) - 1
    return np.asarray(plans[k]) if k >= 0 else np.zeros((0, 2))


def render_drive_clip(log: DriveLog, out: str | Path, seconds: float = 20.0, fps: int = 3,
                      radius: float = 45.0) -> Path:
    """Write the clip of `log` to `out` (a .gif); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import PolyCollection

    scene = log.scene
    ego = scene.ego.states
    stride = max(1, int(round(1.0 / (fps * scene.dt))))
    first = max(0, scene.num_steps - 1 - int(round(seconds / scene.dt)))
    steps = list(range(first, scene.num_steps, stride))
    if steps[-1] != scene.num_steps - 1:
        steps.append(scene.num_steps - 1)
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    seen = ego[steps][:, :2]
    lights, columns = _draw_map(ax, log, seen.min(0) - 1.5 * radius, seen.max(0) + 1.5 * radius)
    agents = PolyCollection([], facecolors="#1f77b4", alpha=0.8, zorder=4)
    me = PolyCollection([], facecolors="#ff7f0e", zorder=6)
    ax.add_collection(agents)
    ax.add_collection(me)
    trail, = ax.plot([], [], "--", color="#ff7f0e", lw=1.0, zorder=5)
    plan, = ax.plot([], [], "-", color="#8c2d04", lw=1.4, zorder=7)
    ax.set_aspect("equal")
    ax.set_xticks([])  # the view moves every frame: ticks would be re-laid out each time
    ax.set_yticks([])
    ax.set_xlabel(f"view {2 * radius:.0f} m wide, north up", fontsize=7)
    title = ax.set_title("", fontsize=7)

    def draw(step: int):
        x, y, h = ego[step, EgoIndex.X], ego[step, EgoIndex.Y], ego[step, EgoIndex.HEADING]
        lights.set_color([_LIGHT[int(v)] for v in scene.light_states[step, columns]])
        agents.set_verts(_agent_boxes(log, step))
        me.set_verts(list(box_corners(np.array([x]), np.array([y]), np.array([h]),
                                      scene.ego.length, scene.ego.width)))
        past = ego[max(0, step - 50): step + 1]
        trail.set_data(past[:, EgoIndex.X], past[:, EgoIndex.Y])
        p = _plan_at(log, step)
        plan.set_data(p[:, 0], p[:, 1])
        ax.set_xlim(x - radius, x + radius)
        ax.set_ylim(y - radius, y + radius)
        speed = np.hypot(ego[step, EgoIndex.VX], ego[step, EgoIndex.VY])
        title.set_text(f"{log.route_id} · {log.planner} · {log.traffic} · t = "
                       f"{step * scene.dt:.1f} s · {speed:.1f} m/s · progress "
                       f"{log.progress[step]:.0f}/{log.route_length:.0f} m"
                       + (f" · {log.termination.value}" if step == scene.num_steps - 1 else ""))
        return agents, me, trail, plan, lights

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    FuncAnimation(fig, draw, frames=steps, blit=False).save(tmp, writer=PillowWriter(fps=fps),
                                                           dpi=80)
    plt.close(fig)
    tmp.replace(out)
    return out
