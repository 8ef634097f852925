"""Shaded cuboid faces drawn into camera views, far to near (painter's algorithm).

Glossary: V cameras, M cuboids, F = 6 faces of 4 corners.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from momworld.data.cameras.rig import CameraRig

__all__ = ["FACES", "clip_near", "draw_cuboids", "face_geometry"]

# corner indices of the six faces (corners 0-3 bottom, 4-7 top, in `box_corners` order)
FACES = np.array([[0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7], [4, 5, 6, 7],
                  [0, 3, 2, 1]])
SUN = np.array([0.35, 0.25, 0.9]) / np.linalg.norm([0.35, 0.25, 0.9])


def face_geometry(corners: np.ndarray):
    """corners (M, 8, 3) -> face corners (M, F, 4, 3), centres (M, F, 3), outward unit normals
    (M, F, 3)."""
    verts = corners[:, FACES]  # (M, F, 4, 3)
    centres = verts.mean(axis=2)  # (M, F, 3)
    normal = np.cross(verts[:, :, 1] - verts[:, :, 0], verts[:, :, 3] - verts[:, :, 0])
    outward = centres - corners.mean(axis=1, keepdims=True)  # (M, F, 3)
    normal = normal * np.sign(np.sum(normal * outward, axis=-1, keepdims=True) + 1e-12)
    normal = normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    return verts, centres, normal


def clip_near(polygon: np.ndarray, near: float) -> np.ndarray:
    """Camera-frame polygon (K, 3) -> its part with z >= near (K', 3), K' may be 0
    (Sutherland-Hodgman against one plane)."""
    out = []
    for i in range(len(polygon)):
        a, b = polygon[i], polygon[(i + 1) % len(polygon)]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)


def _project(cam: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) with z > 0 -> pixels (..., 2)."""
    return np.stack([k[0, 0] * cam[..., 0] / cam[..., 2] + k[0, 2],
                     k[1, 1] * cam[..., 1] / cam[..., 2] + k[1, 2]], axis=-1)


def draw_cuboids(views: np.ndarray, rig: CameraRig, corners: np.ndarray, colours: np.ndarray,
                 emissive: np.ndarray, near: float, max_range: float) -> np.ndarray:
    """Draw cuboids corners (M, 8, 3) (ego frame) with base colours (M, 3) into views
    (V, h, w, 3) uint8; returns new views. Only faces turned towards a camera are drawn, in
    decreasing distance of their centres; each is shaded by its normal against a fixed sun,
    except where `emissive` (M,) bool (lights keep their colour)."""
    verts, centres, normals = face_geometry(corners)
    shade = 0.5 + 0.5 * np.clip(normals @ SUN, 0.0, 1.0)  # (M, F)
    shade = np.where(emissive[:, None], 1.0, shade)
    rgb = np.clip(colours[:, None, :] * shade[..., None], 0, 255).astype(np.uint8)  # (M, F, 3)
    out = views.copy()
    h, w = rig.image_size
    poses, intrinsics = rig.cam_to_ego, rig.intrinsics
    for v in range(len(rig.cameras)):
        rot, pos = poses[v, :3, :3], poses[v, :3, 3]
        to_face = centres - pos  # (M, F, 3)
        dist = np.linalg.norm(to_face, axis=-1)  # (M, F)
        cam = (verts - pos) @ rot  # (M, F, 4, 3) R^T (X - t)
        facing = np.sum(normals * to_face, axis=-1) < 0
        front = cam[..., 2] >= near  # (M, F, 4)
        keep = facing & front.any(axis=-1) & (dist < max_range)
        if not keep.any():
            continue
        image = Image.fromarray(out[v])
        draw = ImageDraw.Draw(image)
        m_idx, f_idx = np.nonzero(keep)
        for i in np.argsort(-dist[m_idx, f_idx], kind="stable"):
            m, f = m_idx[i], f_idx[i]
            poly = cam[m, f] if front[m, f].all() else clip_near(cam[m, f], near)
            if len(poly) < 3:
                continue
            pix = _project(poly, intrinsics[v])
            if (pix.max(axis=0) < 0).any() or pix[:, 0].min() > w or pix[:, 1].min() > h:
                continue
            draw.polygon([tuple(p) for p in pix], fill=tuple(int(c) for c in rgb[m, f]))
        out[v] = np.asarray(image)
    return out
