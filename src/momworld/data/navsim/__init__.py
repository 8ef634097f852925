"""NAVSIM: OpenScene log pickles and nuPlan GeoPackage maps into momworld scenes, the other
way for tests (`export`), navsim's scene filters, and plans in its submission layout."""

from momworld.data.navsim.convert import ConvertConfig, ConvertSummary, convert
from momworld.data.navsim.export import export_navsim
from momworld.data.navsim.filters import SceneFilter, load_filter, select_scenes
from momworld.data.navsim.logs import NavsimError, read_log

__all__ = ["ConvertConfig", "ConvertSummary", "NavsimError", "SceneFilter", "convert",
           "export_navsim", "load_filter", "read_log", "select_scenes"]
