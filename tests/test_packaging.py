"""pyproject.toml: the wheel installs the package and the course's files, and nothing else.

.ci/run checks the real thing in every layout (a clone without symbolic links, a ZIP extracted with
``zipfile``, the sdist and the wheel built from it, an editable install): imports, a solve and a
real-time call from a folder that holds a handout's ``quadrotor.py``; this catches a file added
without listing it.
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


def test_the_wheel_holds_the_package_and_the_course_files_only():
    listed = set(pyproject()["tool"]["hatch"]["build"]["targets"]["wheel"]["only-include"])
    course = {p.name for p in REPO_ROOT.glob("*.py")}
    assert listed == {"planar_quadrotor"} | course
    assert (REPO_ROOT / "planar_quadrotor" / "ocp_spec.json").is_file()


def test_the_sdist_holds_what_the_wheel_holds_by_name():
    targets = pyproject()["tool"]["hatch"]["build"]["targets"]
    wheel, sdist = targets["wheel"]["only-include"], targets["sdist"]["only-include"]
    assert set(wheel) <= set(sdist)
    assert not [entry for entry in sdist if any(c in entry for c in "*?[")], "no patterns: name each file"
    assert all((REPO_ROOT / entry).exists() for entry in sdist), [e for e in sdist if not (REPO_ROOT / e).exists()]


def test_dependencies_match_requirements_txt():
    project = pyproject()["project"]
    runtime = requirement_names(project["dependencies"])
    assert runtime == {"numpy", "scipy", "matplotlib", "sympy", "numba", "pillow"}
    extras = set().union(*(requirement_names(v) for v in project["optional-dependencies"].values()))
    required = requirement_names((REPO_ROOT / "requirements.txt").read_text(encoding="utf-8").splitlines())
    assert runtime | extras == required
    assert not runtime & extras
