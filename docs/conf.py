"""Sphinx configuration of the racbf documentation (MyST Markdown pages, furo theme).

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

project = "racbf"
author = "racbf contributors"
copyright = "racbf contributors"

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon"]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build"]
root_doc = "index"

myst_heading_anchors = 3  # links such as method.md#traffic resolve to the section
myst_enable_extensions = ["dollarmath"]

autodoc_member_order = "bysource"
autodoc_preserve_defaults = True  # signatures show FilterConfig(), not its expanded repr
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True

html_theme = "furo"
html_title = "racbf"
