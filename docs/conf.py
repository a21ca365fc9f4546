"""Sphinx configuration of the SSMM documentation site.

Build (theme: furo, from the ``docs`` extra; warnings are errors):
``python -m sphinx -W --keep-going -b html docs docs/_build/html``.
The Markdown pages are read by myst-parser, the API reference is autodoc on the docstrings, the
examples gallery is sphinx-gallery's: it runs every script of ``examples/`` (but those of
``GALLERY_NOT_RUN``) and writes its pages into ``docs/examples/`` (generated, not committed)."""
import os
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

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx_gallery.gen_gallery"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]

#: examples shown but not run when the docs are built: too slow for CI's docs build (~30 s) or
#: needing an extra the docs do not install (SymPy)
GALLERY_NOT_RUN = ("symbolic_derivations.py",)
# the sweep example's local Dask cluster: its scheduler's INFO log (workers joining and leaving)
# would go to the build's output; read when distributed is first imported, by that example
os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")
sphinx_gallery_conf = {
    "examples_dirs": "../examples",  # one place per example: the scripts users run
    "gallery_dirs": "examples",  # docs/examples/: generated pages, downloads, thumbnails
    "filename_pattern": r"/(?!(%s)$)[^/]+\.py$" % "|".join(n.replace(".", r"\.") for n in GALLERY_NOT_RUN),
    "abort_on_example_error": True,  # a failing example fails the build (CI runs it with -W)
    "within_subsection_order": "FileNameSortKey",  # the file names order the examples
    "download_all_examples": False,
    "remove_config_comments": True,
    "matplotlib_animations": False,
}
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3

autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # signatures as written; no cross-reference warnings from annotations
napoleon_google_docstring = False
napoleon_numpy_docstring = True  # Parameters/Returns sections (numpydoc style)
napoleon_use_rtype = False  # the return type beside each returned name
# Attributes sections as fields of their class: as directives, a dataclass's would be described
# twice (autodoc lists its fields too)
napoleon_use_ivar = True

# furo: a maintained theme; its code blocks scroll sideways instead of cutting long lines
html_theme = "furo"
html_title = f"SSMM co-simulation {release}".strip()  # the version in the sidebar and the tab
html_static_path = ["_static"]
html_css_files = ["ssmm.css"]


#: modules whose docstrings hold plain-text tables, shown as literal blocks as ``--help`` and
#: ``pydoc`` show them: "body" (the CLI's command list: all after the summary line) or "indented"
#: (the kernels' state layout: each block indented under a line not a list item)
PLAIN_TEXT_DOCSTRINGS = {"harness.cli": "body", "ssmm_core.kernels": "indented"}


def _literal_blocks(app, what, name, obj, options, lines):
    """Mark the plain-text tables of the docstrings above as literal blocks (in place)."""
    mode = PLAIN_TEXT_DOCSTRINGS.get(name) if what == "module" else None
    if mode == "body":
        lines[:] = lines[:1] + ["", "::", ""] + ["    " + line for line in lines[1:]]
    elif mode == "indented":
        out, text = [], ""  # text: the last non-blank line
        for line in lines:
            if line[:1].isspace() and line.strip() and text and not text[:1].isspace() \
                    and not text.startswith(("- ", "* ")) and not text.rstrip().endswith("::"):
                out += ["", "::", ""]
            out.append(line)
            text = line if line.strip() else text
        lines[:] = out


def setup(app):
    app.connect("autodoc-process-docstring", _literal_blocks)
