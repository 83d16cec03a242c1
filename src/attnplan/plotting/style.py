"""Shared look: one colour per robot across every figure, and the state colours."""

from __future__ import annotations

# Tableau 10 then the tab20 light tones: distinct, colour-blind friendly first, and stable,
# so that robot i has the same colour in the map, the timeline, the GIF and the HTML page.
ROBOT_PALETTE: tuple[str, ...] = (
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f",
    "#edc948", "#b07aa1", "#ff9da7", "#9c755f", "#bab0ac",
    "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
    "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5",
)
STATE_COLORS = {
    "moving": "#9ecae1",
    "waiting": "#fdae6b",
    "supervised": "#d62728",
}
OBSTACLE_COLOR = "#3b3b3b"
DANGER_COLOR = "#f4a6a6"
FREE_COLOR = "#ffffff"


def robot_color(index: int) -> str:
    """The colour of the robot at ``index`` in its plan (cycles after 20 robots)."""
    return ROBOT_PALETTE[index % len(ROBOT_PALETTE)]
