"""Documentation that cannot rot: one page per command, current with its --help."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from hopperflow.cli import cli

ROOT = Path(__file__).resolve().parent.parent


def _generator():
    spec = importlib.util.spec_from_file_location("gen_command_docs", ROOT / "tools" / "gen_command_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", sorted(cli.commands))
def test_every_command_has_a_current_page(name):
    page = ROOT / "docs" / "commands" / f"{name}.md"
    assert page.exists(), f"run tools/gen_command_docs.py: docs/commands/{name}.md is missing"
    assert page.read_text() == _generator().page(cli, name), f"docs/commands/{name}.md is stale: run tools/gen_command_docs.py"


def test_docs_name_the_formats_and_derivations():
    for name in ("fourstate.md", "langevin.md", "fokker_planck.md", "pipeline.md", "formats.md", "arches.md",
                 "dem.md", "calibration.md", "index.md"):
        assert (ROOT / "docs" / name).stat().st_size > 500, name
