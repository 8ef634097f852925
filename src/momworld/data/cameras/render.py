"""Surround views of a logged scene frame: a small, deterministic rasteriser.

Two passes per camera, painter's order:
1. Ground (inverse perspective mapping). Every pixel whose ray points below the horizon meets
   the ground plane z = 0 at an ego-frame point fixed by the rig alone (precomputed once). The
   frame's map (road surface of lanes and connectors, junction areas, lane markings) is drawn
   as polygons into a bird's-eye label raster around the ego, and each ground pixel looks its
   label up there: exact ground-plane polygons in every view, fully vectorised. Pixels above the
   horizon or beyond `max_range` are sky.
2. Cuboids: agents (height by type) and traffic-light heads over every signalised connector's
   stop line, coloured by the connector's light state. Faces facing the camera are shaded by
   their normal (a fixed sun) and filled far to near by their centre's distance; a face cut by
   the near plane is clipped against it first.

The same scene, step and rig always give the same bytes (no randomness, no threads).
Glossary: V cameras, h x w image, M cuboids.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from momworld.data.cameras.faces import draw_cuboids
from momworld.data.cameras.rig import CameraRig
from momworld.data.geometry import box_corners, pose_to_local, to_local
from momworld.data.schema import AgentIndex, AgentType, EgoIndex, LightState, Scene

__all__ = ["GROUND_COLOURS", "RenderConfig", "SurroundRenderer", "cuboid_corners",
           "signal_heads"]

OFFROAD, ROAD, JUNCTION, MARKING = 0, 1, 2, 3
GROUND_COLOURS = np.array([[96, 110, 84], [70, 70, 74], [84, 80, 78], [225, 225, 215]],
                          np.uint8)  # by ground label
SKY_TOP, SKY_HORIZON = np.array([110, 150, 205.0]), np.array([200, 215, 230.0])
AGENT_RGB = {AgentType.VEHICLE: (40, 90, 190), AgentType.PEDESTRIAN: (200, 50, 50),
             AgentType.BICYCLE: (140, 90, 180), AgentType.STATIC: (130, 130, 130)}
AGENT_HEIGHT = {AgentType.VEHICLE: 1.6, AgentType.PEDESTRIAN: 1.75, AgentType.BICYCLE: 1.5,
                AgentType.STATIC: 1.0}
LIGHT_RGB = {LightState.GREEN: (40, 220, 60), LightState.YELLOW: (255, 200, 0),
             LightState.RED: (235, 30, 30)}


@dataclass(frozen=True)
class RenderConfig:
    bev_resolution: float = 0.25  # m per pixel of the ground label raster
    max_range: float = 80.0  # m, ground farther than this is drawn as sky
    near: float = 0.05  # m, the near clipping plane
    marking_width: float = 0.15  # m
    light_height: float = 4.5  # m, bottom of a signal head over the stop line
    light_size: tuple[float, float, float] = (0.35, 0.35, 0.9)  # length, width, height

    def __post_init__(self) -> None:
        if self.bev_resolution <= 0 or self.max_range <= 0 or self.near <= 0:
            raise ValueError("render bev_resolution, max_range and near must be > 0")


def cuboid_corners(centre_xy: np.ndarray, heading: np.ndarray, size: np.ndarray,
                   base_z: np.ndarray) -> np.ndarray:
    """Boxes (M,) -> corners (M, 8, 3): centre_xy (M, 2), heading (M,), size (M, 3) length,
    width, height, base_z (M,) height of the bottom face."""
    flat = box_corners(centre_xy[:, 0], centre_xy[:, 1], heading, size[:, 0], size[:, 1])
    bottom = np.concatenate([flat, np.broadcast_to(base_z[:, None, None], (len(flat), 4, 1))],
                            axis=-1)  # (M, 4, 3)
    top = bottom.copy()
    top[..., 2] += size[:, 2:3]
    return np.concatenate([bottom, top], axis=1)


def signal_heads(scene: Scene, step: int, cfg: RenderConfig):
    """Signal heads of the connectors that are ever non-green in the log (the signalised
    ones), in the global frame: centres (S, 2), headings (S,), colours (S, 3) by the state at
    `step`. Heads of one incoming lane sit side by side by turn (left, straight, right)."""
    signalised = np.flatnonzero((scene.light_states != LightState.GREEN).any(axis=0))
    centres, headings, colours = [], [], []
    for c in signalised:
        conn = scene.map.connectors[int(c)]
        start, nxt = conn.centerline[0], conn.centerline[1]
        heading = float(np.arctan2(*(nxt - start)[::-1]))
        left = np.array([-np.sin(heading), np.cos(heading)])
        shift = {1: 0.5, 2: -0.5}.get(int(conn.turn), 0.0)  # LEFT, RIGHT
        centres.append(start + left * shift)
        headings.append(heading)
        colours.append(LIGHT_RGB[LightState(int(scene.light_states[step, c]))])
    return (np.asarray(centres, float).reshape(-1, 2), np.asarray(headings, float),
            np.asarray(colours, float).reshape(-1, 3))


class SurroundRenderer:
    """Renders (V, h, w, 3) uint8 views of a scene frame from a rig."""

    def __init__(self, rig: CameraRig, cfg: RenderConfig | None = None) -> None:
        self.rig, self.cfg = rig, cfg or RenderConfig()
        self._ground_xy, self._ground_mask, self._sky = self._ground_lookup()

    def _ground_lookup(self):
        """Per pixel centre: its ray's ground point (V, h, w, 2), where it exists (V, h, w),
        and the sky colour (V, h, w, 3) by the ray's elevation."""
        h, w = self.rig.image_size
        v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
        pix = np.stack([u, v, np.ones_like(u)], axis=-1)  # (h, w, 3)
        k_inv = np.linalg.inv(self.rig.intrinsics)  # (V, 3, 3)
        pose = self.rig.cam_to_ego
        rays = np.einsum("vij,vjk,hwk->vhwi", pose[:, :3, :3], k_inv, pix)  # (V, h, w, 3)
        origin = pose[:, None, None, :3, 3]  # (V, 1, 1, 3)
        down = rays[..., 2] < -1e-6
        t = np.where(down, -origin[..., 2] / np.where(down, rays[..., 2], -1.0), 0.0)
        xy = origin[..., :2] + t[..., None] * rays[..., :2]  # (V, h, w, 2)
        mask = down & (np.abs(xy) < self.cfg.max_range).all(axis=-1)
        elevation = rays[..., 2] / np.linalg.norm(rays, axis=-1)
        mix = np.clip(elevation / 0.5, 0.0, 1.0)[..., None]
        sky = (SKY_HORIZON * (1 - mix) + SKY_TOP * mix).astype(np.uint8)
        return xy, mask, sky

    def _ground_labels(self, scene: Scene, origin: np.ndarray) -> np.ndarray:
        """The map around the ego as a label raster (n, n) uint8, ego frame, row = y."""
        r, res = self.cfg.max_range, self.cfg.bev_resolution
        n = int(np.ceil(2 * r / res))
        image = Image.new("L", (n, n), OFFROAD)
        draw = ImageDraw.Draw(image)

        def pixels(xy: np.ndarray) -> list[tuple[float, float]] | None:
            local = to_local(xy, origin)
            if (local.min(axis=0) > r).any() or (local.max(axis=0) < -r).any():
                return None  # its bounding box misses the raster
            return [tuple(p) for p in (local + r) / res]

        lanes = [*scene.map.lanes, *scene.map.connectors]
        for lane in lanes:
            pts = pixels(np.concatenate([lane.left_boundary, lane.right_boundary[::-1]]))
            if pts is not None:
                draw.polygon(pts, fill=ROAD)
        for junction in scene.map.junctions:
            pts = pixels(junction.polygon)
            if pts is not None:
                draw.polygon(pts, fill=JUNCTION)
        line = max(1, int(round(self.cfg.marking_width / res)))
        for lane in scene.map.lanes:
            for boundary in (lane.left_boundary, lane.right_boundary):
                pts = pixels(boundary)
                if pts is not None:
                    draw.line(pts, fill=MARKING, width=line)
        return np.asarray(image)

    def _ground(self, scene: Scene, origin: np.ndarray) -> np.ndarray:
        """(V, h, w, 3) uint8: sky, then the ground labels looked up per pixel."""
        labels = self._ground_labels(scene, origin)
        n, r, res = labels.shape[0], self.cfg.max_range, self.cfg.bev_resolution
        cells = np.clip(((self._ground_xy + r) / res).astype(np.int64), 0, n - 1)
        ground = GROUND_COLOURS[labels[cells[..., 1], cells[..., 0]]]  # (V, h, w, 3)
        return np.where(self._ground_mask[..., None], ground, self._sky)

    def _cuboids(self, scene: Scene, step: int, origin: np.ndarray):
        """Everything standing on the ground, ego frame: corners (M, 8, 3), colours (M, 3),
        emissive (M,) bool (the signal heads)."""
        valid = scene.agents.valid[step]
        a = scene.agents.states[step, valid]  # (A', 7)
        types = scene.agents.types[valid]
        local = pose_to_local(a[:, [AgentIndex.X, AgentIndex.Y, AgentIndex.HEADING]], origin)
        heights = np.array([AGENT_HEIGHT[AgentType(int(t))] for t in types], float)
        size = np.stack([a[:, AgentIndex.LENGTH], a[:, AgentIndex.WIDTH], heights], axis=-1)
        corners = [cuboid_corners(local[:, :2], local[:, 2], size.reshape(-1, 3),
                                  np.zeros(len(a)))]
        colours = [np.array([AGENT_RGB[AgentType(int(t))] for t in types], float).reshape(-1, 3)]
        centres, headings, light_rgb = signal_heads(scene, step, self.cfg)
        if len(centres):
            poses = pose_to_local(np.concatenate([centres, headings[:, None]], axis=1), origin)
            lsize = np.broadcast_to(np.asarray(self.cfg.light_size), (len(poses), 3))
            corners.append(cuboid_corners(poses[:, :2], poses[:, 2], lsize,
                                          np.full(len(poses), self.cfg.light_height)))
            colours.append(light_rgb)
        emissive = np.arange(sum(map(len, corners))) >= len(a)
        return np.concatenate(corners), np.concatenate(colours), emissive

    def render(self, scene: Scene, step: int) -> np.ndarray:
        """Scene frame `step` -> views (V, h, w, 3) uint8 in the rig's camera order."""
        if not 0 <= step < scene.num_steps:
            raise ValueError(f"step {step} is outside the scene (0 .. {scene.num_steps - 1})")
        origin = scene.ego.states[step, [EgoIndex.X, EgoIndex.Y, EgoIndex.HEADING]]
        views = self._ground(scene, origin)
        corners, colours, emissive = self._cuboids(scene, step, origin)
        if len(corners):
            views = draw_cuboids(views, self.rig, corners, colours, emissive, self.cfg.near,
                                 self.cfg.max_range)
        return views
