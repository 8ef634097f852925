"""Per-frame references to a real dataset's camera images: `metadata.extra["cameras"]`.

Written by `momworld convert nuscenes|navsim`, read by the camera path (the field is described
in `momworld.data.schema`). The value is a dict:
    {"root": str | None,          # folder the files are relative to (None: see "root_hint")
     "root_hint": str,            # what that folder is in the dataset's own layout
     "frames": [ {channel: {"file": str, "timestamp_us": int | None,
                            "width": int | None, "height": int | None,
                            "intrinsics": 3 x 3, "cam_to_ego": 4 x 4}} ]}  # one dict per step
`frames` has one entry per scene step; a step without images (a 10 Hz step between two logged
frames) has {}. `intrinsics` is the pinhole K in pixels; `cam_to_ego` is the camera's pose in
the scene's ego frame AT THAT STEP (x forward, y left, z up, origin on the ground at the ego
reference point the scene's ego track follows: `extra["ego_reference"]`), its rotation columns
the camera's x (right), y (down), z (optical axis) axes: the convention of
`momworld.data.cameras.rig.Camera.cam_to_ego`. The camera's own timestamp may differ from the
step's by tens of milliseconds (nuScenes cameras fire in turn); the ego motion in between is
not compensated.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["CAMERAS_KEY", "camera_entry", "camera_frames", "pose_matrix", "quaternion_matrix",
           "solid_jpeg"]

CAMERAS_KEY = "cameras"


def quaternion_matrix(quaternion) -> np.ndarray:
    """(w, x, y, z) unit quaternion -> (3, 3) rotation matrix."""
    w, x, y, z = (float(q) for q in quaternion)
    norm = np.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pose_matrix(rotation: np.ndarray, translation) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = np.asarray(rotation, np.float64).reshape(3, 3)
    out[:3, 3] = np.asarray(translation, np.float64).reshape(3)
    return out


def camera_entry(file: str, intrinsics, cam_to_ego: np.ndarray, width: int | None = None,
                 height: int | None = None, timestamp_us: int | None = None) -> dict:
    """One camera of one step (JSON-able, rounded to 1e-6)."""
    return {"file": str(file), "timestamp_us": None if timestamp_us is None else int(timestamp_us),
            "width": None if width is None else int(width),
            "height": None if height is None else int(height),
            "intrinsics": np.round(np.asarray(intrinsics, np.float64).reshape(3, 3), 6).tolist(),
            "cam_to_ego": np.round(np.asarray(cam_to_ego, np.float64), 6).tolist()}


def camera_frames(extra: dict) -> list[dict]:
    """The per-step camera dicts of a scene's metadata (empty list when it has none)."""
    refs = extra.get(CAMERAS_KEY)
    return list(refs["frames"]) if isinstance(refs, dict) and "frames" in refs else []


@functools.lru_cache(maxsize=64)
def solid_jpeg(width: int, height: int, shade: int) -> bytes:
    """A small real JPEG of one grey level (what the exporters write as camera files)."""
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (int(width), int(height)), (shade, shade, shade)).save(buffer, "JPEG",
                                                                           quality=90)
    return buffer.getvalue()
