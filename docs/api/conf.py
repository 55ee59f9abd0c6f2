"""Sphinx configuration of hopperflow's API reference (built in CI with warnings as errors).

Build: ``.venv/bin/python -m sphinx -W -b html docs/api docs/api/_build``.
"""
project = "hopperflow"
author = "The hopperflow developers"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.autosummary", "numpydoc"]
autosummary_generate = True
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
exclude_patterns = ["_build"]
html_theme = "alabaster"
# the public names are re-exported from hopperflow; their docstrings are documented there
suppress_warnings = ["autosummary.import_cycle"]
