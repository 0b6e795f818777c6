"""The package's layers and seams, read from the source with ``ast``.

* The course's files (``quadrotor.py``, ``lqr.py``, ``ilqr.py``, the editions) sit at the top of the
  repository and import the package, never a sibling by its top-level name (a handout's file of
  that name in the student's folder would be taken); ``quadrotor.py`` imports nothing of ours, and
  ``lqr.py``, ``ilqr.py`` are thin: each takes its names from the package module of its name.
* No symbolic link anywhere: a checkout without links (Git for Windows, a ZIP) is the same tree.
* The package's modules import each other package-relatively, each only from its own layer or the
  layers below it (``LAYERS``, the table of the README and of ``planar_quadrotor/__init__.py``).
* No module uses another one's private names, and the imports form no circle (an import inside a
  function counts: a run-time circle is still a circle).
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "planar_quadrotor"
COURSE = {p.stem: p for p in sorted(ROOT.glob("*.py"))}
INSIDE = {p.stem: p for p in sorted((ROOT / PACKAGE).glob("*.py")) if p.stem != "__init__"}
#: Every module of the project: the package's by their names, the course's files at the top as "top.<name>".
MODULES = {**INSIDE, **{f"top.{name}": path for name, path in COURSE.items()}}

#: Lowest first; a module may import from its own layer and the layers before it.
LAYERS = {
    "model": {"quadrotor", "checks", "compilation", "kkt", "trajectory_kernels"},
    "riccati": {"lqr"},
    "problem": {"ocp", "tasks"},
    "solvers": {"sqp", "ilqr"},
    "control": {"estimator", "realtime", "mpc", "replanning"},
    "study": {"study"},
    "presentation": {"analysis", "html_report"},
    "editions": {"editions", "quadrotor_2024", "quadrotor_2025"},
}
LEVEL = {name: level for level, names in enumerate(LAYERS.values()) for name in names}
LEVEL.update({f"top.{name}": LEVEL[name] for name in COURSE})


def tree(path):
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def imports(path, known):
    """``[(how, module, names)]``: the project's modules the file imports, with ``how`` one of
    ``"relative"``, ``"package"`` (``planar_quadrotor.x``) or ``"top"`` (``import x``), and the names
    taken (``(name, alias)`` pairs; for a module import, the alias it is bound to)."""
    found = []
    for node in ast.walk(tree(path)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                head, _, rest = alias.name.partition(".")
                if head == PACKAGE and rest in known:
                    found.append(("package", rest, [(rest, alias.asname or alias.name)]))
                elif alias.name in known:
                    found.append(("top", alias.name, [(alias.name, alias.asname or alias.name)]))
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            how = "relative" if node.level else "package" if module.split(".")[0] == PACKAGE else "top"
            inner = module.partition(".")[2] if how == "package" else module
            if how != "top" and not inner:  # from . import x, from planar_quadrotor import x
                for alias in node.names:
                    if alias.name in known:
                        found.append((how, alias.name, [(alias.name, alias.asname or alias.name)]))
            elif inner in known and (how != "top" or node.level == 0):
                found.append((how, inner, [(a.name, a.asname or a.name) for a in node.names]))
    return found


def private_uses(path, known):
    """Private names of other project modules that the file uses: imported or as attributes (also
    through a module imported under another name)."""
    used, bound = [], {}
    for _, module, names in imports(path, known):
        for name, alias in names:
            if name == module:
                bound[alias] = module
            elif name.startswith("_") and module != path.stem:
                used.append(f"from {module} import {name}")
    for node in ast.walk(tree(path)):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound
                and node.attr.startswith("_") and not node.attr.startswith("__")):
            used.append(f"{bound[node.value.id]}.{node.attr}")
    return used


def project_imports(name):
    """The project's modules that module ``name`` (a key of MODULES) imports, by their MODULES keys."""
    found = []
    for how, module, names in imports(MODULES[name], set(INSIDE) | set(COURSE)):
        found.append((how, f"top.{module}" if how == "top" else module, names))
    return found


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_uses_another_ones_private_names(name):
    assert private_uses(MODULES[name], set(INSIDE) | set(COURSE)) == []


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_has_its_layer_and_imports_only_from_below(name):
    assert name in LEVEL, f"{name} is in no layer of LAYERS"
    upward = [module for _, module, _ in project_imports(name) if LEVEL[module] > LEVEL[name]]
    assert upward == [], f"{name} ({LEVEL[name]}) imports from a layer above: {upward}"


@pytest.mark.parametrize("name", sorted(INSIDE))
def test_the_package_imports_itself_relatively(name):
    assert [m for how, m, _ in project_imports(name) if how != "relative"] == []


@pytest.mark.parametrize("name", sorted(COURSE))
def test_the_course_files_import_the_package_not_a_sibling(name):
    found = project_imports(f"top.{name}")
    assert [m for how, m, _ in found if how != "package"] == []
    if name == "quadrotor":
        assert found == [], "quadrotor.py must work alone (NumPy and Matplotlib only)"
    if name in ("lqr", "ilqr"):
        assert {m for _, m, _ in found} == {name}, f"{name}.py takes its names from planar_quadrotor.{name} alone"


def test_no_symbolic_links_in_the_tree():
    listed = subprocess.run(["git", "ls-files", "-s"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode != 0:  # not a git checkout (a ZIP or the sdist): look at the files themselves
        links = [str(p) for p in ROOT.rglob("*") if p.is_symlink()]
    else:
        links = [line.split("\t", 1)[1] for line in listed.stdout.splitlines() if line.startswith("120000")]
    assert links == []


def test_the_package_runs_the_top_level_quadrotor_file():
    code = ("import planar_quadrotor.quadrotor as q, quadrotor as top\n"
            "print(q.__file__ == top.__file__, q.__name__, q.model() == top.model(), q is top)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "planar_quadrotor.quadrotor", "True", "False"]


def test_the_imports_form_no_circle():
    graph = {name: {m for _, m, _ in project_imports(name)} - {name} for name in MODULES}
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


def test_import_ilqr_loads_no_controller():
    code = ("import sys, ilqr\n"
            "print(sorted(m.split('.')[-1] for m in sys.modules if m.startswith('planar_quadrotor.')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    loaded = set(eval(out.stdout))
    assert loaded <= LAYERS["model"] | LAYERS["riccati"] | LAYERS["problem"] | LAYERS["solvers"], loaded


def test_the_checks_find_what_they_look_for(tmp_path):
    # the oracle of the tests above, on made-up modules
    a = tmp_path / "alpha.py"
    a.write_text("import beta as b\nfrom beta import _hidden\nfrom . import gamma\nx = b._other\n"
                 "def f():\n    import planar_quadrotor.gamma as g\n    return g._inner\n", encoding="utf-8")
    known = {"alpha", "beta", "gamma"}
    assert sorted(private_uses(a, known)) == ["beta._other", "from beta import _hidden", "gamma._inner"]
    assert sorted((how, m) for how, m, _ in imports(a, known)) == [
        ("package", "gamma"), ("relative", "gamma"), ("top", "beta"), ("top", "beta")]


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_declares_its_public_names(name):
    if name == "quadrotor":  # the package's quadrotor is the top-level file's module (its __all__)
        return
    declared = [node for node in tree(MODULES[name]).body if isinstance(node, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets)]
    assert declared, f"{name} declares no __all__"
    module = __import__(f"{PACKAGE}.{name}" if name in INSIDE else name.removeprefix("top."), fromlist=["_"])
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert missing == [] and len(set(module.__all__)) == len(module.__all__), missing
