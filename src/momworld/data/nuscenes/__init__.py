"""nuScenes in and out: `convert` (a download, through nuscenes-devkit, into momworld scenes)
and `export` (a momworld data folder in the nuScenes table layout, for tests and benchmarks)."""

from momworld.data.nuscenes.convert import VERSIONS, ConvertConfig, ConvertSummary, convert
from momworld.data.nuscenes.export import ExportError, ExportSummary, export_nuscenes
from momworld.data.nuscenes.tables import NuScenesError

__all__ = ["VERSIONS", "ConvertConfig", "ConvertSummary", "ExportError", "ExportSummary",
           "NuScenesError", "convert", "export_nuscenes"]
