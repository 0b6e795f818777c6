"""Counts an engineer keeps an eye on, read from the source with ``ast`` (a tree given, default this one).

    python scripts/code_metrics.py [ROOT]

* the functions that take more than 8 parameters (``self``/``cls`` not counted), of all functions;
  the compiled kernels (decorated ``@njit``) apart, since they take their workspaces as arguments;
* the names a wheel of the tree installs at the top of site-packages (``pyproject.toml``'s
  ``only-include``; the data files inside the package are not top-level).

Tests, benchmarks and scripts are not counted; links (the course's files inside the package) are
counted once, where they point.
"""
from __future__ import annotations

import ast
import sys
import tomllib
from pathlib import Path


def many_parameters(root, limit=8):
    files = sorted(p for p in root.rglob("*.py") if not p.is_symlink()
                   and not {"tests", "benchmarks", "scripts", ".git"} & set(p.relative_to(root).parts))
    total, many = 0, []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                total += 1
                a = node.args
                names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs if x.arg not in ("self", "cls")]
                if len(names) > limit:
                    many.append((str(path.relative_to(root)), node.name, len(names), _compiled(node)))
    return total, many


def _compiled(node):
    """Whether a function is a Numba kernel (``@njit``, ``@njit(...)``, ``@numba.njit``)."""
    for d in node.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
        if name in ("njit", "jit"):
            return True
    return False


def top_level_names(root):
    wheel = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["hatch"]["build"]
    return sorted(name.removesuffix(".py") for name in wheel["targets"]["wheel"]["only-include"])


def main(argv=None):
    root = Path((argv or sys.argv[1:] or [Path(__file__).resolve().parents[1]])[0]).resolve()
    total, many = many_parameters(root)
    python = [m for m in many if not m[3]]
    print(f"{len(python)} of {total} functions take more than 8 parameters (and {len(many) - len(python)} compiled "
          "kernels, their workspaces as arguments):")
    for path, name, count, compiled in many:
        print(f"  {path}: {name} ({count}){' [kernel]' if compiled else ''}")
    names = top_level_names(root)
    print(f"{len(names)} top-level names in the wheel: {', '.join(names)}")


if __name__ == "__main__":
    main()
