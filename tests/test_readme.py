"""The README documents what the code declares."""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import readme_params  # noqa: E402


def test_parameter_tables_match_the_declarations():
    text = readme_params.README.read_text()
    assert readme_params.render(text) == text, "run python tools/readme_params.py"


def test_every_node_has_a_table():
    text = readme_params.README.read_text()
    tables = set(re.findall(r"<!-- params:(\w+) -->", text))
    assert tables == set(readme_params.declarations())


def test_readme_opens_with_the_two_commands():
    head = readme_params.README.read_text().split("\n## ")[0]
    assert "make run" in head and "make test" in head


def test_ci_runs_the_readme_test_command():
    assert "make test" in (ROOT / ".ci" / "run").read_text()
