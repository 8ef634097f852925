"""`CameraObservation`: an `Observation` with the surround images and their calibration.

The vector fields stay (targets, metrics and the ego status read them); the camera encoder
reads only `images`, `intrinsics`, `cam_to_ego`, `ego_status` and `command`.
Leading dims `*S` are (B,) or (B, H); V cameras, h x w images.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from momworld.data.batch import BatchError, Observation
from momworld.data.cameras.rig import CameraRig

__all__ = ["CameraObservation", "with_images"]


@dataclass
class CameraObservation(Observation):
    """images: (*S, V, 3, h, w) float RGB in [0, 1]; intrinsics: (*S, V, 3, 3);
    cam_to_ego: (*S, V, 4, 4) (see `CameraRig` for the frames)."""

    images: torch.Tensor
    intrinsics: torch.Tensor
    cam_to_ego: torch.Tensor

    def validate(self, name: str = "observation") -> None:
        super().validate(name)
        s = self.lead_shape
        views = self.images.shape[len(s)] if self.images.dim() > len(s) else 0
        expected = {"images": (*s, views, 3, *self.images.shape[-2:]),
                    "intrinsics": (*s, views, 3, 3), "cam_to_ego": (*s, views, 4, 4)}
        for key, shape in expected.items():
            value = getattr(self, key)
            if tuple(value.shape) != shape:
                raise BatchError(f"{name}.{key}: expected shape {shape}, got "
                                 f"{tuple(value.shape)}")

    def flatten(self) -> CameraObservation:
        """(B, H, ...) -> (B*H, ...)."""
        n = len(self.lead_shape)
        return CameraObservation(**{f.name: getattr(self, f.name).flatten(0, n - 1)
                                    for f in fields(self)})


def with_images(obs: Observation, views: np.ndarray, rig: CameraRig,
                intrinsics: np.ndarray | None = None,
                cam_to_ego: np.ndarray | None = None) -> CameraObservation:
    """obs with leading dims (B,) and rendered or loaded views (B, V, h, w, 3) uint8 ->
    a `CameraObservation` with each sample's calibration: intrinsics (B, V, 3, 3) and
    cam_to_ego (B, V, 4, 4) where given (real images), else the rig's repeated."""
    batch = obs.lead_shape[0]
    if views.shape[:2] != (batch, len(rig.cameras)) or views.shape[2:] != (*rig.image_size, 3):
        raise BatchError(f"views: expected ({batch}, {len(rig.cameras)}, {rig.image_size[0]}, "
                         f"{rig.image_size[1]}, 3), got {views.shape}")
    images = torch.from_numpy(np.ascontiguousarray(views)).permute(0, 1, 4, 2, 3)
    images = images.to(torch.float32) / 255.0  # (B, V, 3, h, w)
    k = torch.as_tensor(rig.intrinsics if intrinsics is None else intrinsics,
                        dtype=torch.float32).expand(batch, -1, -1, -1)
    pose = torch.as_tensor(rig.cam_to_ego if cam_to_ego is None else cam_to_ego,
                           dtype=torch.float32).expand(batch, -1, -1, -1)
    base = {f.name: getattr(obs, f.name) for f in fields(Observation)}
    return CameraObservation(**base, images=images, intrinsics=k.contiguous(),
                             cam_to_ego=pose.contiguous())
