"""Sphinx configuration of the torchrl_tdp documentation (``make docs``; CI builds it with -W)."""
import os
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MINARI_DATASETS_PATH", str(ROOT / "build" / "docs-minari"))
# the tutorials' networks are tiny: one thread is as fast, and does not spin against other jobs
torch.set_num_threads(1)

project = "torchrl_tdp"
author = "the torchrl_tdp developers"
copyright = "2026, the torchrl_tdp developers"
from torchrl_tdp import __version__ as release  # noqa: E402

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "tutorials_src"]
html_theme = "furo"
html_title = f"torchrl_tdp {release}"

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
myst_heading_anchors = 3

sphinx_gallery_conf = {
    "examples_dirs": "tutorials_src",
    "gallery_dirs": "tutorials",
    "filename_pattern": r"/\d\d_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "abort_on_example_error": True,
    "within_subsection_order": "FileNameSortKey",
}
