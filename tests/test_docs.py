"""Documentation that cannot rot: one page per command, current with its --help."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from _names import resolve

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


USER_PAGES = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]


@pytest.mark.parametrize("page", USER_PAGES, ids=lambda p: p.name)
def test_pages_link_to_files_that_exist(page):
    import re

    text = page.read_text()
    for target in re.findall(r"\]\(([^)#\s]+)\)", text):
        if "://" in target:
            continue
        assert (page.parent / target).exists(), f"{page.name}: link to {target} which does not exist"
    for path in re.findall(r"`((?:benchmarks|tests|tools|examples|docs|src/hopperflow)/[\w./-]+\.(?:py|md|toml|rst|ipynb))`",
                           text):
        if any(c.isupper() for c in Path(path).stem) and Path(path).stem.isupper():
            continue  # a placeholder such as NAME.toml
        assert (ROOT / path).exists(), f"{page.name}: names {path}, which does not exist"


@pytest.mark.parametrize("page", USER_PAGES, ids=lambda p: p.name)
def test_pages_name_code_that_exists(page):
    import re

    for name in sorted(set(re.findall(r"`(hopperflow(?:\.[A-Za-z_]\w*)+)", page.read_text()))):
        try:
            resolve(name)
        except (ImportError, AttributeError) as exc:
            raise AssertionError(f"{page.name}: `{name}` does not exist ({exc})") from None


@pytest.mark.parametrize("page", [p for p in USER_PAGES if p.name != "DEVELOPING.md"], ids=lambda p: p.name)
def test_user_pages_hold_no_development_notes(page):
    import re

    text = page.read_text()
    for pattern in (r"\bissue \d+", r"issue is silent", r"\(a review measurement\)"):
        assert not re.search(pattern, text, re.I), f"{page.name}: development note {pattern!r}"
