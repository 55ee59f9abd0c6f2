"""The API reference (docs/api) builds with Sphinx and numpydoc with warnings as errors, and lists
every public name."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import hopperflow as hf

DOCS = Path(__file__).resolve().parents[1] / "docs" / "api"


def test_api_reference_builds_without_warnings(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("numpydoc")
    src = tmp_path / "api"
    shutil.copytree(DOCS, src, ignore=shutil.ignore_patterns("generated", "_build"))
    res = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(src),
                          str(tmp_path / "html")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-4000:]
    pages = {p.name for p in (tmp_path / "html" / "generated").glob("hopperflow.*.html")}
    missing = [n for n in hf.__all__ if n not in ("__version__", "EVENT_COLUMNS") and f"hopperflow.{n}.html" not in pages]
    assert not missing, missing
