"""Sphinx configuration of the viability-sweeps documentation (Sphinx + MyST Markdown).

Build (warnings are errors, as in CI)::

    .venv/bin/python -m sphinx -W --keep-going -b html docs docs/_build/html
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # document the checkout, also when it is not installed

project = "viability-sweeps"
author = "viability-sweeps contributors"
copyright = "the viability-sweeps contributors"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3  # "#robust-sets"-style links to headings of levels 1-3
myst_dmath_double_inline = True

autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "signature"
napoleon_google_docstring = True
napoleon_numpy_docstring = True

html_theme = "alabaster"
html_title = "viability-sweeps"
html_theme_options = {
    "description": "Viable and robust sets of legged-robot running models",
    "fixed_sidebar": True,
}

# ---- docstrings: |X| is a set size, not a reStructuredText substitution ------------------
#
# The docstrings write set sizes and norms as |Q_V|, |S| or |f_x / f_y|. In reStructuredText
# that is a substitution reference (an error when undefined), so outside inline literals and
# roles the bars are escaped and render as written.

_LITERAL = re.compile(r"(``.*?``|`[^`]*`)")
_BARS = re.compile(r"(?<![\\|])\|(?=[^\s|])([^|\n]*?[^\s|\\])\|(?!\|)")


def _escape_bars(line: str) -> str:
    parts = _LITERAL.split(line)
    parts[::2] = [_BARS.sub(r"\\|\1\\|", p) for p in parts[::2]]
    return "".join(parts)


def _docstring_bars(app, what, name, obj, options, lines: list[str]) -> None:
    lines[:] = [_escape_bars(line) for line in lines]


def setup(app):
    app.connect("autodoc-process-docstring", _docstring_bars)
    return {"parallel_read_safe": True}
