"""Build the course kit from the master notebook with Otter Assign: student version, autograder zip, solutions.

    python grading/build.py [--out DIR] [--edition fall2022|all]

For each edition (default: all; today the Fall 2022 one), into ``DIR/<edition>/`` (default ``DIR`` =
``grading/dist``):

* ``student/``: the notebook to hand out (solutions replaced by stubs, public tests in ``tests/``)
  beside the only helper module it imports (``quadrotor.py``);
* ``autograder/``: ``<name>-autograder_<time>.zip`` (Gradescope's format, graded locally by
  ``otter run`` or ``grading/grade.py``) and the solution notebook it was made from;
* ``solution/``: the solution notebook alone, with its helper module, without Otter's markers.

The master notebook is staged in a temporary folder with the helper module and the grader's files
(``oracles.py``, ``tasks.json``, ``optima.json``), ``otter assign`` runs there, and the time-limit
plugin (``quadrotor_time_limit.py``) is added at the root of the zip, where Gradescope imports it.
"""
from __future__ import annotations

import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PLUGIN = HERE / "quadrotor_time_limit.py"

#: edition -> (master notebook, handed-out notebook name, helper modules staged beside it, grader's files)
EDITIONS = {
    "fall2022": (HERE / "master.ipynb", "project1.ipynb", [ROOT / "quadrotor.py"],
                 [HERE / "oracles.py", HERE / "tasks.json", HERE / "optima.json"]),
}

#: what a student version must never import: the modules that hold the solutions
FORBIDDEN = ("lqr", "ilqr", "planar_quadrotor")


def build(edition, out):
    """Build one edition into ``out / edition``; returns the paths of the three views."""
    master, name, helpers, grader_files = EDITIONS[edition]
    target = out / edition
    if target.exists():
        shutil.rmtree(target)
    with tempfile.TemporaryDirectory(prefix=f"kit-{edition}-") as stage:
        stage = Path(stage)
        shutil.copy(master, stage / name)
        for path in helpers + grader_files:
            shutil.copy(path, stage / path.name)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
        run = subprocess.run([sys.executable, "-m", "otter", "assign", name, str(stage / "dist")], cwd=stage, env=env,
                             capture_output=True, text=True)
        if run.returncode != 0:
            raise SystemExit(f"otter assign failed for {edition}:\n{run.stdout}\n{run.stderr}")
        shutil.copytree(stage / "dist", target)
    zips = glob.glob(str(target / "autograder" / "*.zip"))
    if len(zips) != 1:
        raise SystemExit(f"expected one autograder zip in {target / 'autograder'}, found {zips}")
    with zipfile.ZipFile(zips[0], "a") as zf:  # Gradescope runs run_otter.py from the zip's root: the plugin imports there
        zf.write(PLUGIN, PLUGIN.name)
    shutil.copy(PLUGIN, target / "autograder" / PLUGIN.name)  # grade.py puts this folder on the path
    solution = target / "solution"
    solution.mkdir()
    write_clean_solution(target / "autograder" / name, solution / name)
    for path in helpers:
        shutil.copy(path, solution / path.name)
    check_student(target / "student" / name)
    return {"student": target / "student" / name, "autograder": Path(zips[0]), "solution": solution / name}


def write_clean_solution(source, target):
    """The autograder's solution notebook without Otter's solution and prompt markers (a reader's copy)."""
    import nbformat

    nb = nbformat.read(source, as_version=4)
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        kept, prompt = [], False
        for line in cell.source.splitlines():
            stripped = line.rstrip()
            if stripped.endswith("# BEGIN PROMPT"):
                prompt = True
            elif stripped.endswith("# END PROMPT"):
                prompt = False
            elif not prompt and not re.search(r"# (BEGIN SOLUTION( NO PROMPT)?|END SOLUTION)$", stripped):
                kept.append(re.sub(r"\s*# SOLUTION$", "", line))
        cell.source = "\n".join(kept).strip("\n")
    nbformat.write(nb, target)


def imported_modules(notebook):
    """The top-level module names a notebook's code cells import."""
    import ast

    import nbformat

    names = set()
    for cell in nbformat.read(notebook, as_version=4).cells:
        if cell.cell_type != "code":
            continue
        source = "\n".join(line for line in cell.source.splitlines() if not line.lstrip().startswith(("%", "!")))
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module.split(".")[0])
    return names


def check_student(notebook):
    """The student version imports none of the modules that hold the solutions."""
    bad = imported_modules(notebook) & set(FORBIDDEN)
    if bad:
        raise SystemExit(f"{notebook} imports {sorted(bad)}: a student version may import only its quadrotor module")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=HERE / "dist", help="output folder (default grading/dist)")
    parser.add_argument("--edition", choices=[*EDITIONS, "all"], default="all")
    args = parser.parse_args(argv)
    editions = list(EDITIONS) if args.edition == "all" else [args.edition]
    for edition in editions:
        if not EDITIONS[edition][0].exists():
            print(f"{edition}: {EDITIONS[edition][0].name} not found, skipped")
            continue
        views = build(edition, args.out.resolve())
        for view, path in views.items():
            print(f"{edition} {view}: {path}")


if __name__ == "__main__":
    main()
