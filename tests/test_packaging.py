"""pyproject.toml: every module of the repository root is installed, with the data it reads.

.ci/run checks the real thing (``pip install .`` into a fresh environment, imports
and a solve from another folder); this catches a module added without listing it.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
tomllib = pytest.importorskip("tomllib")  # Python 3.11+


def pyproject():
    return tomllib.loads((REPO_ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def requirement_names(lines):
    return {re.split(r"[<>=!~\[; ]", line.strip(), maxsplit=1)[0].lower()
            for line in lines if line.strip() and not line.lstrip().startswith("#")}


def test_every_root_module_and_the_spec_are_in_the_wheel():
    listed = set(pyproject()["tool"]["hatch"]["build"]["targets"]["wheel"]["only-include"])
    modules = {p.name for p in REPO_ROOT.glob("*.py")}
    assert modules <= listed, f"not installed: {sorted(modules - listed)}"
    assert "ocp_spec.json" in listed
    assert {p for p in listed if not (REPO_ROOT / p).exists()} == set()


def test_dependencies_match_requirements_txt():
    project = pyproject()["project"]
    runtime = requirement_names(project["dependencies"])
    assert runtime == {"numpy", "scipy", "matplotlib", "sympy", "numba", "pillow"}
    extras = set().union(*(requirement_names(v) for v in project["optional-dependencies"].values()))
    required = requirement_names((REPO_ROOT / "requirements.txt").read_text(encoding="utf-8").splitlines())
    assert runtime | extras == required
    assert not runtime & extras
