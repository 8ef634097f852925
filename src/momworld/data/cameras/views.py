"""Rendered surround views for the batches of a `MomWorldDataset` (the camera encoder's input).

`CameraViews.attach(batch)` turns the batch's current, history and future observations into
`CameraObservation`s: for every sample it renders the logged scene at the same log steps the
dataset encoded (t, the history step or t again where v_t = 0, and the H rollout steps), each
in its own ego frame, as the vector observations are. A frame stored with the data folder
(`momworld generate --cameras`: the manifest entry's views file, checked against its sha256)
is read from there when it was rendered with the same rig; any other frame is rendered here.
Frames are kept in a small LRU cache, since consecutive samples share most of them.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import fields, replace

import numpy as np

from momworld.data.batch import Batch, PlannerInputs
from momworld.data.cameras.inputs import CameraObservation, with_images
from momworld.data.cameras.render import RenderConfig, SurroundRenderer
from momworld.data.cameras.real import ReferencedViews, camera_references, reference_rig
from momworld.data.cameras.rig import CameraRig, folder_rig
from momworld.data.cameras.store import StoredViews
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
    """Reads, renders and caches the views of a dataset's frames; `attach` adds them to
    batches. rig: by default the data folder's `cameras.json`, else the six-camera
    nuScenes-like rig; for a converted folder whose scenes reference real camera files
    (`data.cameras.real`), the referenced channels at that rig's image size, each frame with
    its own calibration. image_root: the folder real camera files are relative to where the
    references do not say it (else `MOMWORLD_CAMERA_ROOT`)."""

    def __init__(self, dataset, rig: CameraRig | None = None, cfg: RenderConfig | None = None,
                 cache_frames: int = 256, image_root: str | None = None) -> None:
        self.dataset, self.rig = dataset, rig or folder_rig(dataset.folder)
        self.image_root = image_root
        self.real = self._real_rig()
        if self.real is not None:
            self.rig = self.real.rig
        self.renderer = SurroundRenderer(self.rig, cfg)
        self.cache_frames = cache_frames
        self._cache: OrderedDict[tuple[int, int], tuple] = OrderedDict()
        self._stored: dict[int, StoredViews | None] = {}
        self.counts = {"real": 0, "stored": 0, "rendered": 0}  # where the frames came from

    def _real_rig(self) -> ReferencedViews | None:
        """A reader of real images when the folder's first scene references camera files."""
        if not len(getattr(self.dataset, "entries", [])):
            return None
        scene = self.dataset.scene(0)
        if not camera_references(scene):
            return None
        h, w = self.rig.image_size
        return ReferencedViews(reference_rig(scene, h, w, self.image_root), self.image_root)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_cache"], state["_stored"] = OrderedDict(), {}  # open files stay here
        return state

    def stored(self, scene_index: int) -> StoredViews | None:
        """The scene's stored views file when the manifest lists one of this rig, else None."""
        if scene_index not in self._stored:
            from momworld.data.integrity import verify_scene_file

            entry = self.dataset.entries[scene_index]
            found = None
            if getattr(entry, "views", ""):
                path = self.dataset.folder / entry.views
                verify_scene_file(path, entry.views_sha256)  # damaged: one line naming it
                found = StoredViews(path)
                if not found.matches(self.rig):
                    found.close()
                    found = None
            self._stored[scene_index] = found
        return self._stored[scene_index]

    def _load(self, scene_index: int, step: int) -> tuple:
        """(views (V, h, w, 3) uint8, intrinsics (V, 3, 3), cam_to_ego (V, 4, 4))."""
        if self.real is not None:
            scene = self.dataset.scene(scene_index)
            if camera_references(scene):
                self.counts["real"] += 1
                return self.real.frame(scene, step)
        stored = self.stored(scene_index)
        if stored is not None and stored.has(step):
            views = stored.frame(step)
            self.counts["stored"] += 1
        else:
            views = self.renderer.render(self.dataset.scene(scene_index), step)
            self.counts["rendered"] += 1
        return views, self.rig.intrinsics, self.rig.cam_to_ego

    def frame_views(self, scene_index: int, step: int) -> tuple:
        """(views, intrinsics, cam_to_ego) of one logged frame, cached (see `_load`)."""
        key = (int(scene_index), int(step))
        hit = self._cache.get(key)
        if hit is None:
            hit = self._load(*key)
            self._cache[key] = hit
            if len(self._cache) > self.cache_frames:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return hit

    def frame(self, scene_index: int, step: int) -> np.ndarray:
        """(V, h, w, 3) uint8 views of one logged frame (real, stored, else rendered)."""
        return self.frame_views(scene_index, step)[0]

    def _views(self, keys: list[list[tuple[int, int]]]):
        """keys (B, F) of (scene, step) -> views (B, F, V, h, w, 3), intrinsics (B, F, V, 3, 3),
        cam_to_ego (B, F, V, 4, 4)."""
        got = [[self.frame_views(s, t) for s, t in row] for row in keys]
        return tuple(np.stack([np.stack([g[i] for g in row]) for row in got]) for i in range(3))

    def _steps(self, batch: Batch, count: int | None = None) -> list[list[tuple[int, int]]]:
        meta, inputs = batch.meta, batch.inputs
        return [[(int(s), int(f)) for f in sample_frames(
            self.dataset.config, self.dataset.scene_dt(int(s)), int(t), bool(v))[:count]]
            for s, t, v in zip(meta.scene_index, meta.time_index,
                               inputs.history_valid > 0.5, strict=True)]

    def _with(self, obs, views, k, pose, frame: int):
        return with_images(obs, views[:, frame], self.rig, k[:, frame], pose[:, frame])

    def attach_inputs(self, batch: Batch) -> PlannerInputs:
        """The batch's planner inputs with camera observations (current and history only:
        what planning needs, without the future targets' views)."""
        views, k, pose = self._views(self._steps(batch, 2))
        return replace(batch.inputs, current=self._with(batch.inputs.current, views, k, pose, 0),
                       history=self._with(batch.inputs.history, views, k, pose, 1))

    def attach(self, batch: Batch) -> Batch:
        """The same batch with camera observations (current, history, future targets)."""
        views, k, pose = self._views(self._steps(batch))
        b, frames = views.shape[:2]  # (B, 2 + H, V, h, w, 3)
        future = batch.targets.future_observations  # (B, H, ...)
        flat = with_images(future.flatten(), views[:, 2:].reshape(-1, *views.shape[2:]),
                           self.rig, k[:, 2:].reshape(-1, *k.shape[2:]),
                           pose[:, 2:].reshape(-1, *pose.shape[2:]))
        future_cam = CameraObservation(**{f.name: getattr(flat, f.name).unflatten(
            0, (b, frames - 2)) for f in fields(flat)})
        inputs = batch.inputs
        new_inputs = replace(inputs, current=self._with(inputs.current, views, k, pose, 0),
                             history=self._with(inputs.history, views, k, pose, 1))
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
