"""A pinhole camera rig fixed to the ego vehicle, stored as data (a JSON-able dict).

Frames: the ego frame is x forward, y left, z up (metres, origin at the box centre on the
ground). Each camera frame is OpenCV's: x right, y down, z along the optical axis. A camera
maps an ego-frame point X (3,) to pixels by x_cam = R^T (X - t) with (R, t) = `cam_to_ego`,
then (u, v) = (fx x / z + cx, fy y / z + cy). Pixel (0, 0) is the top-left pixel's corner.

Glossary: V cameras, N points, h x w image size.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["RIG_FILE", "Camera", "CameraRig", "NUSCENES_LIKE_LAYOUT", "camera_rotation",
           "folder_rig", "nuscenes_like_rig", "write_rig"]

RIG_FILE = "cameras.json"  # a data folder's camera rig (absent: `nuscenes_like_rig()`)

# name, yaw (deg, counter-clockwise from +x), horizontal field of view (deg): nuScenes' six
# cameras (the back camera is wider), mounted at the roof near the box centre.
NUSCENES_LIKE_LAYOUT = (
    ("CAM_FRONT", 0.0, 70.0),
    ("CAM_FRONT_RIGHT", -55.0, 70.0),
    ("CAM_BACK_RIGHT", -110.0, 70.0),
    ("CAM_BACK", 180.0, 110.0),
    ("CAM_BACK_LEFT", 110.0, 70.0),
    ("CAM_FRONT_LEFT", 55.0, 70.0),
)


def camera_rotation(yaw: float, pitch: float = 0.0) -> np.ndarray:
    """R (3, 3) whose columns are the camera's x (right), y (down), z (forward) axes in the ego
    frame, for a camera looking along `yaw` (rad, ccw from +x) tilted down by `pitch` (rad)."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    forward = np.array([cy * cp, sy * cp, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)  # z x x = y in a right-handed camera frame
    return np.stack([right, down, forward], axis=1)


@dataclass(frozen=True)
class Camera:
    """One pinhole camera.

    intrinsics: (3, 3) K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels.
    cam_to_ego: (4, 4) the camera's pose in the ego frame (rotation columns = camera axes).
    """

    name: str
    intrinsics: np.ndarray
    cam_to_ego: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        if self.intrinsics.shape != (3, 3) or self.cam_to_ego.shape != (4, 4):
            raise ValueError(f"camera {self.name}: intrinsics must be (3, 3) and cam_to_ego "
                             f"(4, 4), got {self.intrinsics.shape} and {self.cam_to_ego.shape}")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"camera {self.name}: image size must be positive")


@dataclass(frozen=True)
class CameraRig:
    """V cameras with one image size (h, w)."""

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        if not self.cameras:
            raise ValueError("a camera rig needs at least one camera")
        sizes = {(c.height, c.width) for c in self.cameras}
        if len(sizes) != 1:
            raise ValueError(f"all cameras of a rig need one image size, got {sorted(sizes)}")

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def image_size(self) -> tuple[int, int]:  # (h, w)
        return self.cameras[0].height, self.cameras[0].width

    @property
    def intrinsics(self) -> np.ndarray:  # (V, 3, 3)
        return np.stack([c.intrinsics for c in self.cameras])

    @property
    def cam_to_ego(self) -> np.ndarray:  # (V, 4, 4)
        return np.stack([c.cam_to_ego for c in self.cameras])

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """Ego-frame points (N, 3) -> camera-frame points (V, N, 3)."""
        pose = self.cam_to_ego
        rot, trans = pose[:, :3, :3], pose[:, :3, 3]  # (V, 3, 3), (V, 3)
        return np.einsum("vji,vnj->vni", rot, points[None] - trans[:, None])  # R^T (X - t)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ego-frame points (N, 3) -> pixels (V, N, 2) and depth z (V, N).

        Pixels are only meaningful where depth > 0 (in front of the camera)."""
        cam = self.to_camera(points)  # (V, N, 3)
        depth = cam[..., 2]
        safe = np.where(np.abs(depth) < 1e-9, 1e-9, depth)
        k = self.intrinsics  # (V, 3, 3)
        u = k[:, 0, 0, None] * cam[..., 0] / safe + k[:, 0, 2, None]
        v = k[:, 1, 1, None] * cam[..., 1] / safe + k[:, 1, 2, None]
        return np.stack([u, v], axis=-1), depth

    def visible(self, points: np.ndarray, near: float = 0.1) -> np.ndarray:
        """(V, N) bool: the point projects inside camera v's image, in front of it."""
        uv, depth = self.project(points)
        h, w = self.image_size
        return ((depth > near) & (uv[..., 0] >= 0) & (uv[..., 0] < w)
                & (uv[..., 1] >= 0) & (uv[..., 1] < h))

    def to_dict(self) -> dict:
        """A JSON-able description (stored next to rendered images)."""
        return {"cameras": [{"name": c.name, "width": c.width, "height": c.height,
                             "intrinsics": c.intrinsics.tolist(),
                             "cam_to_ego": c.cam_to_ego.tolist()} for c in self.cameras]}

    @classmethod
    def from_dict(cls, data: dict) -> CameraRig:
        try:
            cams = tuple(Camera(c["name"], np.asarray(c["intrinsics"], float),
                                np.asarray(c["cam_to_ego"], float), int(c["width"]),
                                int(c["height"])) for c in data["cameras"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"camera rig description: missing or bad field {exc}") from None
        return cls(cams)


def nuscenes_like_rig(height: int = 128, width: int = 352, mount_height: float = 1.6,
                      pitch_deg: float = 0.0) -> CameraRig:
    """Six cameras like nuScenes' (`NUSCENES_LIKE_LAYOUT`), square pixels, principal point at
    the image centre, mounted `mount_height` m above the ground 0.5 m ahead of the box centre
    (the back camera 1 m behind it)."""
    cams = []
    for name, yaw_deg, hfov_deg in NUSCENES_LIKE_LAYOUT:
        focal = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        k = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
        pose = np.eye(4)
        yaw = np.radians(yaw_deg)
        pose[:3, :3] = camera_rotation(yaw, np.radians(pitch_deg))
        x = -1.0 if name == "CAM_BACK" else 0.5
        pose[:3, 3] = [x, 0.0, mount_height]
        cams.append(Camera(name, k, pose, width, height))
    return CameraRig(tuple(cams))


def write_rig(folder: str | Path, rig: CameraRig) -> Path:
    """Store `rig` as the data folder's `cameras.json` (written whole or not at all)."""
    from momworld.data.scene_io import atomic_write_bytes

    path = Path(folder) / RIG_FILE
    atomic_write_bytes(path, json.dumps(rig.to_dict(), indent=1).encode())
    return path


def folder_rig(folder: str | Path) -> CameraRig:
    """The rig stored in a data folder's `cameras.json`, else the default six-camera rig."""
    path = Path(folder) / RIG_FILE
    if not path.is_file():
        return nuscenes_like_rig()
    try:
        return CameraRig.from_dict(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError, ValueError) as exc:
        raise ValueError(f"{path}: not a camera rig description ({exc})") from None
