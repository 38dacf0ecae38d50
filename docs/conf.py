"""Sphinx configuration of the documentation site (``sphinx-build -W -b html docs docs/_build/html``).

The key reference is generated here from the settings declarations (bilateral.studies.keys), the API reference
from the docstrings (autosummary), and the gallery by running every script of ``examples/`` (sphinx-gallery).
"""

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from bilateral import __version__  # noqa: E402
from bilateral.studies.keys import reference_rst  # noqa: E402

HERE = Path(__file__).resolve().parent
os.environ.setdefault("BILATERAL_DOCS", "1")

project = "bilateral"
author = "the bilateral developers"
copyright = "2026, the bilateral developers"
version = release = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx_gallery.gen_gallery",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "bench/*.md", "_generated/*", "**/*.ipynb", "**/*.py.md5", "**/*.zip",
                    "**/*.codeobj.json", "sg_execution_times.rst", "**/sg_execution_times.rst"]
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3
suppress_warnings = ["myst.header", "ref.python"]  # (ambiguous short names in docstrings: many classes have an `r`)

autosummary_generate = True
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"
napoleon_google_docstring = False
napoleon_numpy_docstring = True

html_theme = "furo"
html_title = f"bilateral {__version__}"
html_static_path = ["_static"]
html_favicon = "_static/favicon.svg"

sphinx_gallery_conf = {
    "examples_dirs": str(HERE.parent / "examples"),
    "gallery_dirs": str(HERE / "auto_examples"),
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "show_memory": False,
    "abort_on_example_error": True,
    "write_computation_times": False,      # (its page loads a table library from a CDN: nothing is fetched here)
}

# the key reference, from the declarations (it cannot drift from what the reader reads)
generated = HERE / "_generated"
generated.mkdir(exist_ok=True)
(generated / "keys.rst").write_text(reference_rst())
