"""Rendered surround views for the batches of a `MomWorldDataset` (the camera encoder's input).

`CameraViews.attach(batch)` turns the batch's current, history and future observations into
`CameraObservation`s: for every sample it renders the logged scene at the same log steps the
dataset encoded (t, the history step or t again where v_t = 0, and the H rollout steps), each
in its own ego frame, as the vector observations are. Frames are kept in a small LRU cache,
since consecutive samples share most of them.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import fields, replace

import numpy as np

from momworld.data.batch import Batch, PlannerInputs
from momworld.data.cameras.inputs import CameraObservation, with_images
from momworld.data.cameras.render import RenderConfig, SurroundRenderer
from momworld.data.cameras.rig import CameraRig, folder_rig
from momworld.data.sampling import interval_steps

__all__ = ["CameraCollate", "CameraViews", "camera_views_for", "sample_frames"]


def sample_frames(config, dt: float, t: int, history_valid: bool) -> np.ndarray:
    """Log steps (2 + H,) of a sample at step t: [t, history, rollout 1..H], as the dataset
    builds them (the history step is t itself where v_t = 0)."""
    history = interval_steps(config.history_interval, dt, "history_interval")
    rollout = interval_steps(config.rollout_interval, dt, "rollout_interval")
    future = t + rollout * np.arange(1, config.rollout_steps + 1)
    return np.concatenate([[t, t - history if history_valid else t], future]).astype(np.int64)


class CameraViews:
    """Renders and caches the views of a dataset's frames; `attach` adds them to batches.
    rig: by default the data folder's `cameras.json`, else the six-camera nuScenes-like rig."""

    def __init__(self, dataset, rig: CameraRig | None = None, cfg: RenderConfig | None = None,
                 cache_frames: int = 256) -> None:
        self.dataset, self.rig = dataset, rig or folder_rig(dataset.folder)
        self.renderer = SurroundRenderer(self.rig, cfg)
        self.cache_frames = cache_frames
        self._cache: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()

    def frame(self, scene_index: int, step: int) -> np.ndarray:
        """(V, h, w, 3) uint8 views of one logged frame."""
        key = (int(scene_index), int(step))
        views = self._cache.get(key)
        if views is None:
            views = self.renderer.render(self.dataset.scene(key[0]), key[1])
            self._cache[key] = views
            if len(self._cache) > self.cache_frames:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return views

    def sample_views(self, scene_index: int, t: int, history_valid: bool) -> np.ndarray:
        """(2 + H, V, h, w, 3) views of one sample's frames (see `sample_frames`)."""
        dt = self.dataset.scene_dt(scene_index)
        steps = sample_frames(self.dataset.config, dt, t, history_valid)
        return np.stack([self.frame(scene_index, s) for s in steps])

    def attach_inputs(self, batch: Batch) -> PlannerInputs:
        """The batch's planner inputs with camera observations (current and history only:
        what planning needs, without rendering the future targets)."""
        inputs, meta = batch.inputs, batch.meta
        frames = [sample_frames(self.dataset.config, self.dataset.scene_dt(int(s)), int(t),
                                bool(v))[:2] for s, t, v in zip(
            meta.scene_index, meta.time_index, inputs.history_valid > 0.5, strict=True)]
        views = np.stack([[self.frame(int(s), f) for f in fs]
                          for s, fs in zip(meta.scene_index, frames, strict=True)])
        return replace(inputs, current=with_images(inputs.current, views[:, 0], self.rig),
                       history=with_images(inputs.history, views[:, 1], self.rig))

    def attach(self, batch: Batch) -> Batch:
        """The same batch with camera observations (current, history, future targets)."""
        meta, inputs = batch.meta, batch.inputs
        views = np.stack([self.sample_views(int(s), int(t), bool(v)) for s, t, v in zip(
            meta.scene_index, meta.time_index, inputs.history_valid > 0.5, strict=True)])
        b, frames = views.shape[:2]  # (B, 2 + H, V, h, w, 3)
        future = batch.targets.future_observations  # (B, H, ...)
        flat = with_images(future.flatten(), views[:, 2:].reshape(-1, *views.shape[2:]),
                           self.rig)
        future_cam = CameraObservation(**{f.name: getattr(flat, f.name).unflatten(
            0, (b, frames - 2)) for f in fields(flat)})
        new_inputs = replace(inputs, current=with_images(inputs.current, views[:, 0], self.rig),
                             history=with_images(inputs.history, views[:, 1], self.rig))
        return replace(batch, inputs=new_inputs,
                       targets=replace(batch.targets, future_observations=future_cam))



class CameraCollate:
    """`collate` followed by `CameraViews.attach`: a DataLoader collate_fn for the camera
    encoder (picklable, so each loader worker renders with its own cache)."""

    def __init__(self, dataset, rig: CameraRig | None = None) -> None:
        self.views = CameraViews(dataset, rig)

    def __call__(self, samples: list) -> Batch:
        from momworld.data.collate import collate

        return self.views.attach(collate(samples))


def camera_views_for(dataset, config) -> CameraViews | None:
    """Views of `dataset` for a model whose `config` uses the camera encoder, else None."""
    if config.model.encoder.kind.value != "camera":
        return None
    return CameraViews(dataset)
