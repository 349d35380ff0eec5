"""Sphinx configuration of the documentation site (``make docs``).

The pages are Markdown (MyST); the API reference is autodoc over the docstrings, which are in
the numpy style (napoleon reads them). The build is strict: ``make docs`` and
``tests/test_docs_site.py`` run it with ``-W -n`` (every warning an error, every
cross-reference checked).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

project = "illusion"
author = "the illusion authors"
copyright = "the illusion authors, MIT licence"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "illusion_docs",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build"]

myst_enable_extensions = ["colon_fence", "deflist", "dollarmath"]
# Headings get anchors (``page.md#a-heading``) down to level 4, so links into a page are
# checked like any other reference.
myst_heading_anchors = 4

# Quotes stay as typed: the pages quote code, messages and TOML.
smartquotes = False

nitpicky = True
# The references that do not resolve, each group with why. Everything else must resolve: a
# role to a name that is not documented (a typo, a renamed function) fails the build.
nitpick_ignore_regex: list[tuple[str, str]] = [
    # Objects of other projects (NumPy, pandas, matplotlib, the standard library): the site is
    # built offline (no intersphinx inventories to fetch), so they have no target here.
    (
        r"py:.*",
        r"(numpy|scipy|pandas|matplotlib|gymnasium|dask|collections|warnings|difflib|csv"
        r"|logging|os|pathlib|typing|enum|json|functools|concurrent|multiprocessing|signal)"
        r"(\..*)?",
    ),
]
# Roles that are not ours: the docstrings of gymnasium's Wrapper.reset and .step, which the
# wrappers' methods in gym_wrappers.py inherit, refer to gymnasium's own objects (no
# inventory offline).
nitpick_ignore: list[tuple[str, str]] = [
    ("py:attr", "env"),
    ("py:meth", "env.step"),
    ("py:meth", "self.action"),
]

# ``ILLUSION_DOCS_ALL_REFS=1 make docs`` lists every reference the two lists above let pass
# (the objects of other projects still pass): what is left to fix in the docstrings.
if os.environ.get("ILLUSION_DOCS_ALL_REFS"):
    nitpick_ignore = []
    nitpick_ignore_regex = nitpick_ignore_regex[:1]

autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the docstrings give the types (with shapes); hints would repeat
autodoc_default_options = {"members": True, "ignore-module-all": True}
# napoleon reads the numpy-style sections. The types of Parameters, Returns and Attributes are
# prose (``(n, 2) array``, ``float or None``), kept as text (illusion_docs turns an attribute's
# ``:type:`` into text too); the roles in the text are the references checked.
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_param = False
napoleon_use_rtype = False
napoleon_use_ivar = False
napoleon_preprocess_types = False

html_theme = "alabaster"
html_title = "illusion"
html_theme_options = {
    "page_width": "1280px",
    "sidebar_width": "250px",
    "body_max_width": "none",
    "description": "Sensor-induced illusions on robotic agents",
}
html_static_path: list[str] = []
