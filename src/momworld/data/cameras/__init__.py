"""Surround cameras: a pinhole rig stored as data and a renderer of its views of a scene."""

from momworld.data.cameras.inputs import CameraObservation, with_images
from momworld.data.cameras.rig import (Camera, CameraRig, camera_rotation, folder_rig,
                                       nuscenes_like_rig, write_rig)
from momworld.data.cameras.views import CameraViews
from momworld.data.cameras.render import RenderConfig, SurroundRenderer

__all__ = ["Camera", "CameraObservation", "CameraRig", "CameraViews", "RenderConfig",
           "SurroundRenderer", "camera_rotation", "folder_rig", "nuscenes_like_rig",
           "with_images", "write_rig"]
