"""Real camera images of converted scenes (nuScenes / NAVSIM), read through their references.

`momworld convert` records every step's camera files and calibration in
`metadata.extra["cameras"]` (`momworld.data.camera_refs`: per step {channel: file, intrinsics,
cam_to_ego, width, height}). `ReferencedViews.frame(scene, step)` loads the rig's channels of
one step with PIL, resizes each image to the rig's size (bilinear) and scales its intrinsics
to match: with pixel (0, 0) the top-left pixel's corner (`rig.py`), resizing W x H -> w x h
maps u -> u w / W and v -> v h / H, so K' = diag(w / W, h / H, 1) K; the extrinsics are the
step's own. A step without images (a 10 Hz step between two 2 Hz camera frames) takes the
nearest step that has them (the earlier one on a tie), as the converted log's cameras fire
at their own rate.

The files are relative to the references' "root"; where the converter could not know it
(None), pass `image_root` or set `MOMWORLD_CAMERA_ROOT` to the folder the references'
"root_hint" names. Glossary: V cameras, h x w the rig's image size.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

from momworld.data.camera_refs import CAMERAS_KEY, camera_frames
from momworld.data.cameras.rig import Camera, CameraRig
from momworld.data.schema import Scene

__all__ = ["ROOT_ENV", "ReferencedViews", "camera_references", "reference_rig",
           "resized_intrinsics"]

ROOT_ENV = "MOMWORLD_CAMERA_ROOT"


def camera_references(scene: Scene) -> list[dict]:
    """The scene's per-step camera dicts (empty: the scene has no real images)."""
    return camera_frames(scene.metadata.extra)


def resized_intrinsics(intrinsics: np.ndarray, source_wh: tuple[int, int],
                       target_wh: tuple[int, int]) -> np.ndarray:
    """K (3, 3) of a W x H image -> K of the same image resized to w x h."""
    sx, sy = target_wh[0] / source_wh[0], target_wh[1] / source_wh[1]
    return np.diag([sx, sy, 1.0]) @ np.asarray(intrinsics, np.float64)


def _root(scene: Scene, image_root: str | Path | None) -> Path:
    refs = scene.metadata.extra.get(CAMERAS_KEY, {})
    root = image_root or refs.get("root") or os.environ.get(ROOT_ENV)
    if not root:
        raise ValueError(f"scene {scene.metadata.scene_id}: its camera files are relative to "
                         f"{refs.get('root_hint', 'the dataset folder')}; give that folder as "
                         f"image_root or in {ROOT_ENV}")
    return Path(root)


def _nearest_step(frames: list[dict], step: int, channels: list[str]) -> int:
    have = np.array([all(c in f for c in channels) for f in frames])
    if not have.any():
        raise ValueError(f"no step has all of the cameras {', '.join(channels)}")
    candidates = np.flatnonzero(have)
    return int(candidates[np.argmin(np.abs(candidates - step) * 2 + (candidates > step))])


def _load(path: Path, size_wh: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """(h, w, 3) uint8 of the image at `path` resized to size_wh, and its own (W, H)."""
    try:
        with Image.open(path) as image:
            source = image.size
            rgb = image.convert("RGB")
            if rgb.size != size_wh:
                rgb = rgb.resize(size_wh, Image.Resampling.BILINEAR)
            return np.asarray(rgb, np.uint8), source
    except FileNotFoundError:
        raise ValueError(f"{path}: camera image not found (is the image root right?)") from None
    except OSError as exc:
        raise ValueError(f"{path}: not a readable image ({exc})") from None


def reference_rig(scene: Scene, height: int, width: int,
                  image_root: str | Path | None = None) -> CameraRig:
    """A rig of the channels of the scene's first step with images, at h x w, calibrated as
    that step (the image sizes from the references, else read from the files' headers)."""
    frames = camera_references(scene)
    first = next((f for f in frames if f), None)
    if first is None:
        raise ValueError(f"scene {scene.metadata.scene_id}: no camera references")
    cams = []
    for name in sorted(first):
        ref = first[name]
        source = (ref.get("width"), ref.get("height"))
        if None in source:
            with Image.open(_root(scene, image_root) / ref["file"]) as image:
                source = image.size
        k = resized_intrinsics(np.asarray(ref["intrinsics"]), source, (width, height))
        cams.append(Camera(name, k, np.asarray(ref["cam_to_ego"], np.float64), width, height))
    return CameraRig(tuple(cams))


class ReferencedViews:
    """Loads the `rig`'s channels of a scene step at the rig's image size."""

    def __init__(self, rig: CameraRig, image_root: str | Path | None = None) -> None:
        self.rig, self.image_root = rig, image_root

    def frame(self, scene: Scene, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """views (V, h, w, 3) uint8, intrinsics (V, 3, 3) of the resized images, cam_to_ego
        (V, 4, 4) of one step, in the rig's camera order."""
        frames = camera_references(scene)
        if not 0 <= step < len(frames):
            raise ValueError(f"scene {scene.metadata.scene_id}: step {step} has no camera "
                             f"references ({len(frames)} steps referenced)")
        channels = self.rig.names
        refs = frames[_nearest_step(frames, step, channels)]
        root = _root(scene, self.image_root)
        h, w = self.rig.image_size
        views, ks, poses = [], [], []
        for name in channels:
            ref = refs[name]
            image, source = _load(root / ref["file"], (w, h))
            views.append(image)
            ks.append(resized_intrinsics(np.asarray(ref["intrinsics"]), source, (w, h)))
            poses.append(np.asarray(ref["cam_to_ego"], np.float64))
        return np.stack(views), np.stack(ks), np.stack(poses)
