"""Sphinx configuration of the SSMM documentation site.

Build (theme: furo, from the ``docs`` extra): ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (warnings are errors).
The Markdown pages are read by myst-parser, the API reference is autodoc on the docstrings."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # document the checkout's sources, not another installed copy

project = "SSMM co-simulation"
author = "SSMM co-simulation developers"
copyright = "SSMM co-simulation developers"
try:
    from importlib.metadata import version as _version
    release = _version("ssmm")
except Exception:  # noqa: BLE001 - not installed: the docs still build
    release = ""
version = ".".join(release.split(".")[:2])

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3

autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # signatures as written; no cross-reference warnings from annotations
napoleon_google_docstring = False
napoleon_numpy_docstring = False

# furo: a maintained theme; its code blocks scroll sideways instead of cutting long lines
html_theme = "furo"
html_title = f"SSMM co-simulation {release}".strip()  # the version in the sidebar and the tab
html_static_path = ["_static"]
html_css_files = ["ssmm.css"]
