"""Figures, animations and the interactive viewer. The only package that imports matplotlib
or plotly; each module draws one kind of view, and style.py keeps colours consistent."""
