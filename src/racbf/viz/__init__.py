"""Figures: per-crash forensics (paper Fig. 2), responsibility surfaces (Fig. 3), reports.

Plotting uses matplotlib's object API with the Agg canvas (no display needed); import the
submodules directly, e.g. ``from racbf.viz.surfaces import responsibility_surface``.
"""
