"""`manifest.json` of a generated data folder: format version, arguments, one entry a scene."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from momworld.data.errors import DataError
from momworld.data.scene_io import FORMAT_VERSION, atomic_write_bytes

__all__ = ["MANIFEST_NAME", "Manifest", "ManifestError", "SceneEntry", "read_manifest",
           "write_manifest"]

MANIFEST_NAME = "manifest.json"


class ManifestError(DataError):
    """A data folder has no manifest, a broken one, or one of another format version."""


@dataclass
class SceneEntry:
    """file: path relative to the data folder; frames: logged steps; sha256 of the file;
    views / views_sha256: the scene's stored surround views (`momworld generate --cameras`,
    `data.cameras.store`), "" where none are stored."""

    scene_id: str
    file: str
    network: str
    frames: int
    sha256: str
    seed: int = 0
    agents_per_frame: float = 0.0
    split: str = ""  # "train" / "val" where the source fixes it (nuScenes); "" splits by network
    views: str = ""
    views_sha256: str = ""


@dataclass
class Manifest:
    format_version: int = FORMAT_VERSION
    arguments: dict = field(default_factory=dict)
    scenes: list[SceneEntry] = field(default_factory=list)

    @property
    def networks(self) -> list[str]:
        return sorted({s.network for s in self.scenes})

    @property
    def total_frames(self) -> int:
        return sum(s.frames for s in self.scenes)


def read_manifest(folder: str | Path) -> Manifest:
    path = Path(folder) / MANIFEST_NAME
    if not Path(folder).is_dir():
        raise ManifestError(f"{folder}: no such data folder")
    if not path.is_file():
        raise ManifestError(f"{folder}: no {MANIFEST_NAME} (not a momworld data folder; "
                            "make one with `momworld generate`)")
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ManifestError(f"{path}: unreadable manifest ({exc})") from exc
    version = raw.get("format_version")
    if version != FORMAT_VERSION:
        raise ManifestError(f"{path}: format version {version}, this momworld writes and reads "
                            f"version {FORMAT_VERSION}")
    try:
        scenes = [SceneEntry(**s) for s in raw.get("scenes", [])]
    except TypeError as exc:
        raise ManifestError(f"{path}: malformed scene entry ({exc})") from exc
    return Manifest(version, raw.get("arguments", {}), scenes)


def write_manifest(folder: str | Path, manifest: Manifest) -> None:
    """Atomic write; scenes sorted by id so the file is deterministic."""
    data = asdict(manifest)
    data["scenes"] = sorted(data["scenes"], key=lambda s: s["scene_id"])
    text = json.dumps(data, indent=1, sort_keys=True) + "\n"
    atomic_write_bytes(Path(folder) / MANIFEST_NAME, text.encode())
