"""Rendered surround views stored with a data folder (`momworld generate --cameras`).

Layout: `cameras/<scene_id>.npz` per scene, next to `scenes/`, listed in the manifest entry
(`views` path, `views_sha256`), written through a temporary file and renamed. The file is a
zip of `.npy` members with fixed timestamps (the same scene, rig and interval give the same
bytes):
    steps.npy        (F,) int64 log steps stored (every `interval` seconds from step 0)
    rig.npy          (n,) uint8 the rig's JSON (`CameraRig.to_dict`, sorted keys)
    f<step:06d>.npy  (V, h, w, 3) uint8 the views of one step, in the rig's camera order
Members are deflated one by one, so reading a frame decompresses only that frame (~17 kB a
frame of six 128 x 352 views of the SUMO world, 800 kB raw).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from momworld.data.cameras.render import RenderConfig, SurroundRenderer
from momworld.data.cameras.rig import CameraRig
from momworld.data.scene_io import atomic_write_bytes
from momworld.data.schema import Scene

__all__ = ["VIEWS_DIR", "StoredViews", "ViewsFileError", "rig_json", "stored_steps",
           "views_file", "views_to_bytes", "write_scene_views"]

VIEWS_DIR = "cameras"
_FIXED_TIME = (1980, 1, 1, 0, 0, 0)


class ViewsFileError(ValueError):
    """A stored views file is truncated, corrupt, or not made for the rig in use."""


def views_file(scene_id: str) -> str:
    """Path of a scene's views file, relative to the data folder."""
    return f"{VIEWS_DIR}/{scene_id}.npz"


def rig_json(rig: CameraRig) -> str:
    """The rig's canonical JSON text (what a views file records)."""
    return json.dumps(rig.to_dict(), sort_keys=True)


def stored_steps(num_steps: int, dt: float, interval: float) -> np.ndarray:
    """(F,) int64 steps 0, s, 2s, ... < num_steps with s = round(interval / dt) >= 1."""
    if not interval > 0:
        raise ValueError(f"camera interval must be positive, got {interval}")
    stride = max(1, int(round(interval / dt)))
    return np.arange(0, num_steps, stride, dtype=np.int64)


def _member(zf: zipfile.ZipFile, name: str, array: np.ndarray) -> None:
    info = zipfile.ZipInfo(f"{name}.npy", date_time=_FIXED_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(array), allow_pickle=False)
    zf.writestr(info, buf.getvalue())


def views_to_bytes(steps: np.ndarray, views: list[np.ndarray], rig: CameraRig) -> bytes:
    """Deterministic bytes of a views file: steps (F,), views F x (V, h, w, 3) uint8."""
    expected = (len(rig.cameras), *rig.image_size, 3)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        _member(zf, "steps", np.asarray(steps, np.int64))
        _member(zf, "rig", np.frombuffer(rig_json(rig).encode(), np.uint8))
        for step, frame in zip(steps, views, strict=True):
            if frame.shape != expected or frame.dtype != np.uint8:
                raise ValueError(f"views of step {step}: expected uint8 {expected}, got "
                                 f"{frame.dtype} {frame.shape}")
            _member(zf, f"f{int(step):06d}", frame)
    return buf.getvalue()


def write_scene_views(scene: Scene, path: str | Path, rig: CameraRig, interval: float,
                      cfg: RenderConfig | None = None) -> str:
    """Render `scene` every `interval` seconds with `rig` into the views file `path`
    (atomically); returns the file's sha256."""
    renderer = SurroundRenderer(rig, cfg)
    steps = stored_steps(scene.num_steps, scene.metadata.dt, interval)
    data = views_to_bytes(steps, [renderer.render(scene, int(s)) for s in steps], rig)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


class StoredViews:
    """Read access to one views file; `frame(step)` decompresses only that step's member.
    The caller checks the file's sha256 against the manifest first (`verify_scene_file`)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._npz = np.load(self.path, allow_pickle=False)
            self.steps = np.asarray(self._npz["steps"], np.int64)
            self.rig = CameraRig.from_dict(json.loads(bytes(self._npz["rig"]).decode()))
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise ViewsFileError(f"{self.path}: truncated or corrupt views file "
                                 f"({type(exc).__name__}: {exc}); re-run `momworld generate "
                                 "--cameras` on the folder to render it again") from None
        self._members = set(self._npz.files)

    def matches(self, rig: CameraRig) -> bool:
        """Whether the file was rendered with `rig` (same cameras, calibration and size)."""
        return rig_json(self.rig) == rig_json(rig)

    def has(self, step: int) -> bool:
        return f"f{int(step):06d}" in self._members

    def frame(self, step: int) -> np.ndarray:
        """(V, h, w, 3) uint8 views of a stored step."""
        key = f"f{int(step):06d}"
        if key not in self._members:
            raise KeyError(f"{self.path}: step {step} is not stored")
        try:
            return self._npz[key]
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise ViewsFileError(f"{self.path}: corrupt member {key} ({exc}); re-run "
                                 "`momworld generate --cameras` on the folder") from None

    def close(self) -> None:
        self._npz.close()
