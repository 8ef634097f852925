"""Pictures for checking scenes and plans by eye."""

from momworld.viz.scene import AGENT_COLOURS, LIGHT_COLOURS, draw_scene, render_scene

__all__ = ["AGENT_COLOURS", "LIGHT_COLOURS", "draw_scene", "render_scene"]
