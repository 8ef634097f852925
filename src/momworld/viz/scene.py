"""Bird's-eye view of a scene at one time step, in the ego frame (x forward, y left, metres).

Drawn: drivable area (lanes, connectors, junctions), lane lines, connectors coloured by their
light state at that step, agents as oriented boxes coloured by type, the ego box, the ego's
history (dashed) and future (solid).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from momworld.data.geometry import box_corners, pose_to_local, to_local
from momworld.data.schema import AgentIndex, AgentType, EgoIndex, LightState, Scene

__all__ = ["AGENT_COLOURS", "LIGHT_COLOURS", "draw_scene", "render_scene"]

AGENT_COLOURS = {AgentType.VEHICLE: "#1f77b4", AgentType.PEDESTRIAN: "#d62728",
                 AgentType.BICYCLE: "#9467bd", AgentType.STATIC: "#7f7f7f"}
LIGHT_COLOURS = {LightState.GREEN: "#2ca02c", LightState.YELLOW: "#ffbf00",
                 LightState.RED: "#d62728"}


def _lane_polygon(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    return np.concatenate([left, right[::-1]], axis=0)  # (2P, 2)


def _drivable_area(scene: Scene, origin: np.ndarray, radius: float):
    """The drivable area near the ego as one shapely geometry in the ego frame."""
    from shapely import Polygon, unary_union

    polys = []
    for lane in [*scene.map.lanes, *scene.map.connectors]:
        pts = to_local(_lane_polygon(lane.left_boundary, lane.right_boundary), origin)
        if np.abs(pts).min(axis=1).max() > radius * 1.5 and np.abs(pts).max() > radius * 3:
            continue
        poly = Polygon(pts).buffer(0)
        if not poly.is_empty:
            polys.append(poly)
    for junction in scene.map.junctions:
        poly = Polygon(to_local(junction.polygon, origin)).buffer(0)
        if not poly.is_empty:
            polys.append(poly)
    return unary_union(polys) if polys else None


def _fill(ax, geometry, **kwargs) -> None:
    parts = getattr(geometry, "geoms", [geometry])
    for part in parts:
        if part.geom_type != "Polygon":
            continue
        x, y = part.exterior.xy
        ax.fill(x, y, **kwargs)
        for hole in part.interiors:
            hx, hy = hole.xy
            ax.fill(hx, hy, color="white", zorder=kwargs.get("zorder", 0))


def _draw_map(ax, scene: Scene, step: int, origin: np.ndarray, radius: float) -> None:
    area = _drivable_area(scene, origin, radius)
    if area is not None:
        _fill(ax, area, color="#e6e6e6", zorder=0, linewidth=0)
    for lane in scene.map.lanes:
        for line, style in ((lane.left_boundary, "-"), (lane.right_boundary, "-")):
            pts = to_local(line, origin)
            ax.plot(pts[:, 0], pts[:, 1], style, color="#9a9a9a", lw=0.6, zorder=1)
        c = to_local(lane.centerline, origin)
        ax.plot(c[:, 0], c[:, 1], ":", color="#c0c0c0", lw=0.5, zorder=1)
    for k, conn in enumerate(scene.map.connectors):
        c = to_local(conn.centerline, origin)
        colour = LIGHT_COLOURS[LightState(int(scene.light_states[step, k]))]
        ax.plot(c[:, 0], c[:, 1], "-", color=colour, lw=0.9, alpha=0.8, zorder=2)


def _draw_boxes(ax, corners: np.ndarray, colours: list[str], zorder: int) -> None:
    for box, colour in zip(corners, colours):
        ax.fill(box[:, 0], box[:, 1], color=colour, alpha=0.75, zorder=zorder, lw=0)
        front = box[:2].mean(axis=0)  # front edge centre marks the heading
        centre = box.mean(axis=0)
        ax.plot([centre[0], front[0]], [centre[1], front[1]], color="black", lw=0.6,
                zorder=zorder + 1)


def draw_scene(ax, scene: Scene, step: int, radius: float = 60.0,
               history: float = 3.0, future: float = 6.0) -> None:
    """Draw `scene` at time index `step` on a matplotlib axis, in the ego frame."""
    ego = scene.ego.states
    origin = ego[step, [EgoIndex.X, EgoIndex.Y, EgoIndex.HEADING]]
    _draw_map(ax, scene, step, origin, radius)
    valid = scene.agents.valid[step]
    a = scene.agents.states[step, valid]  # (A', 7)
    if len(a):
        local = pose_to_local(a[:, [AgentIndex.X, AgentIndex.Y, AgentIndex.HEADING]], origin)
        corners = box_corners(local[:, 0], local[:, 1], local[:, 2], a[:, AgentIndex.LENGTH],
                              a[:, AgentIndex.WIDTH])  # (A', 4, 2)
        types = scene.agents.types[valid]
        _draw_boxes(ax, corners, [AGENT_COLOURS[AgentType(int(t))] for t in types], 4)
        small = types == int(AgentType.PEDESTRIAN)  # sub-metre boxes: add a visible marker
        ax.scatter(local[small, 0], local[small, 1], s=9, color=AGENT_COLOURS[AgentType.PEDESTRIAN],
                   zorder=5)
    ego_box = box_corners(np.zeros(1), np.zeros(1), np.zeros(1), scene.ego.length,
                          scene.ego.width)
    _draw_boxes(ax, ego_box, ["#ff7f0e"], 6)
    span_h, span_f = int(round(history / scene.dt)), int(round(future / scene.dt))
    past = to_local(ego[max(0, step - span_h): step + 1, :2], origin)
    ahead = to_local(ego[step: step + span_f + 1, :2], origin)
    ax.plot(past[:, 0], past[:, 1], "--", color="#ff7f0e", lw=1.2, zorder=7, label="history")
    ax.plot(ahead[:, 0], ahead[:, 1], "-", color="#8c2d04", lw=1.4, zorder=7, label="future")
    ax.set_xlim(-radius, radius)
    ax.set_ylim(-radius, radius)
    ax.set_aspect("equal")
    ax.set_xlabel("x forward [m]")
    ax.set_ylabel("y left [m]")
    ax.legend(loc="upper right", fontsize=7)


def _draw_cameras(fig, scene: Scene, step: int, views=None, rig=None) -> None:
    """The surround views (given, e.g. stored with the data folder, else rendered with `rig`,
    default the nuScenes-like one) in a 2 x 3 grid right of the BEV axis."""
    from momworld.data.cameras import SurroundRenderer, nuscenes_like_rig

    rig = rig or nuscenes_like_rig()
    if views is None:
        views = SurroundRenderer(rig).render(scene, step)  # (V, h, w, 3)
    grid = fig.add_gridspec(2, 3, left=0.42, right=0.99, bottom=0.3, top=0.7, wspace=0.03)
    layout = ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK",
              "CAM_BACK_RIGHT"]
    order = layout if set(layout) <= set(rig.names) else rig.names[:6]
    for slot, name in enumerate(order):
        ax = fig.add_subplot(grid[slot // 3, slot % 3])
        ax.imshow(views[rig.names.index(name)])
        ax.set_title(name, fontsize=7)
        ax.axis("off")


def render_scene(scene: Scene, time: float, out: str | Path, radius: float = 60.0,
                 cameras: bool = False, camera_views=None) -> Path:
    """Draw the scene at `time` seconds from its start into a PNG at `out`; returns the path.
    cameras=True adds the six surround views right of the bird's-eye view: camera_views(step)
    -> (views (V, h, w, 3), rig) where given (the data folder's stored views), else rendered."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if time < 0 or time > (scene.num_steps - 1) * scene.dt + 1e-9:
        raise ValueError(f"time {time} s is outside the scene (0 .. "
                         f"{(scene.num_steps - 1) * scene.dt:.1f} s)")
    step = int(round(time / scene.dt))
    if cameras:
        fig = plt.figure(figsize=(18, 7))
        ax = fig.add_axes([0.03, 0.08, 0.36, 0.84])
        views, rig = camera_views(step) if camera_views is not None else (None, None)
        _draw_cameras(fig, scene, step, views, rig)
    else:
        fig, ax = plt.subplots(figsize=(7, 7))
    draw_scene(ax, scene, step, radius)
    ax.set_title(f"{scene.metadata.scene_id} ({scene.metadata.network}) t = {step * scene.dt:.1f} s",
                 fontsize=9)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
