"""docs/paper-map.md names real code and real tests (a docs test that can fail)."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from _names import resolve

ROOT = Path(__file__).resolve().parents[1]
TEXT = (ROOT / "docs" / "paper-map.md").read_text()
NAMES = sorted(set(re.findall(r"`(hopperflow(?:\.\w+)+)`", TEXT)))
TESTS = sorted(set(re.findall(r"`(tests/[\w/]+\.py)::(\w+)`", TEXT)))


def test_the_map_names_enough_of_the_paper():
    assert len(NAMES) > 40 and len(TESTS) > 30
    for item in ("Eq. 1", "Eq. 2", "Eq. 3", "Eq. 4", "Eq. 5", "Fig. 1(b)", "Fig. 2(b)", "Fig. 3(a)", "Fig. 4(b)",
                 "0.595", "116.7", "0.301", "0.89"):
        assert item in TEXT, item


@pytest.mark.parametrize("name", NAMES)
def test_every_named_object_exists(name):
    resolve(name)


@pytest.mark.parametrize("path,func", TESTS)
def test_every_named_test_exists(path, func):
    tree = ast.parse((ROOT / path).read_text())
    names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert func in names, f"{path} has no test {func}"
