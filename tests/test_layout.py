"""The modules' seams: no module uses another one's private names, and the imports form no circle.

Read from the source with ``ast``: every ``from module import _name``, every
``module._name`` of one of the project's modules, and every import (at the top
or inside a function: a run-time circle is still a circle).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULES = {p.stem: p for p in sorted(ROOT.glob("*.py"))}


def tree(name):
    return ast.parse(MODULES[name].read_text(encoding="utf-8"), filename=str(MODULES[name]))


def imports(name):
    """``{module: [names...]}``: the project's modules ``name`` imports, and what it takes from them."""
    found = {}
    for node in ast.walk(tree(name)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in MODULES:
                    found.setdefault(alias.name, [])
        elif isinstance(node, ast.ImportFrom) and node.module in MODULES and node.level == 0:
            found.setdefault(node.module, []).extend(alias.name for alias in node.names)
    return found


def private_uses(name):
    """Private names of other project modules that ``name`` uses: imported or as attributes."""
    used = [f"from {module} import {n}" for module, names in imports(name).items() for n in names
            if n.startswith("_") and module != name]
    imported = set(imports(name))
    for node in ast.walk(tree(name)):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in imported
                and node.attr.startswith("_") and not node.attr.startswith("__")):
            used.append(f"{node.value.id}.{node.attr}")
    return used


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_uses_another_ones_private_names(name):
    assert private_uses(name) == []


def test_the_imports_form_no_circle():
    graph = {name: set(imports(name)) - {name} for name in MODULES}
    state = {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                raise AssertionError("import circle: " + " -> ".join(path + [node, nxt]))
            if nxt not in state:
                visit(nxt, path + [node])
        state[node] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [])


def test_the_check_finds_what_it_looks_for(tmp_path, monkeypatch):
    # the oracle of the two tests above, on a made-up pair of modules
    a = tmp_path / "alpha.py"
    b = tmp_path / "beta.py"
    a.write_text("import beta\nfrom beta import _hidden\nx = beta._other\n", encoding="utf-8")
    b.write_text("def f():\n    import alpha\n", encoding="utf-8")
    monkeypatch.setattr(__import__(__name__), "MODULES", {"alpha": a, "beta": b})
    assert sorted(private_uses("alpha")) == ["beta._other", "from beta import _hidden"]
    with pytest.raises(AssertionError, match="import circle"):
        test_the_imports_form_no_circle()
