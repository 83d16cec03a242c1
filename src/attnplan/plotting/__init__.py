"""Figures, animations and the interactive viewer. The only package that imports matplotlib
or plotly; each module draws one kind of view, and style.py keeps colours consistent."""

# The static views, in drawing order; kept here so that the CLI can list them without
# importing matplotlib.
VIEWS = ("workspace", "space", "tree", "replan", "timeline", "speed", "compare")
