"""The grading kit (grading/): built with otter-grader, it grades known-good and known-bad submissions.

The kit is built once into a temporary folder (``grading/build.py``); ``grading/grade.py`` then grades one
folder of submissions made from the kit's own notebooks: the solution (full marks), the untouched student
version (0, without crashing) and copies of the solution with one defect each, every one of which must
lose exactly the points of the questions it breaks, with feedback that names the error.  Needs
``otter-grader`` (skipped without it).
"""
from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

pytest.importorskip("otter", reason="the grading kit needs otter-grader (pip install otter-grader)")

#: the file builds the kit and grades eleven notebooks with iLQR solves: about 5 to 7 minutes on 2 cores
pytestmark = pytest.mark.slow
nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[1]
GRADING = ROOT / "grading"
sys.path.insert(0, str(GRADING))

import build  # noqa: E402  (grading/build.py)

POINTS = {"q1": 10, "q2a": 10, "q2b": 20, "q3": 20, "q4a": 15, "q4b": 25}

#: defect name -> (what is replaced in the solution notebook, by what, the questions it breaks, feedback words)
DEFECTS = {
    # (a) the source report's Part 3 recursion: k_n repeats K_n's formula and p_n repeats P_n's
    "a_report_part3_recursion": ([
        ("K, k = np.zeros((steps, 2, 6)), np.zeros((steps, 2))\n    P, p = np.zeros((steps + 1, 6, 6)), "
         "np.zeros((steps + 1, 6))\n    P[steps] = Q_N",
         "K, k = np.zeros((steps, 2, 6)), np.zeros((steps, 2, 6))\n    P, p = np.zeros((steps + 1, 6, 6)), "
         "np.zeros((steps + 1, 6, 6))\n    P[steps] = Q_N"),
        ("k[n] = -np.linalg.solve(H, B[n].T @ g)", "k[n] = -np.linalg.solve(H, B[n].T @ P_next @ A[n])"),
        ("p[n] = A[n].T @ g + A[n].T @ P_next @ B[n] @ k[n]",
         "p[n] = Q + A[n].T @ P_next @ A[n] + A[n].T @ P_next @ B[n] @ K[n]"),
    ], {"q3"}, "repeats the formula of K_n"),
    # (b) the source report's Part 4 feedforward -(R + B'PB)^{-1} B'p_{n+1} + r_n; the iLQR runs on it
    "b_report_part4_feedforward": ([
        ("k[n] = -H_inv @ (B[n].T @ p[n + 1] + r[n])", "k[n] = -H_inv @ (B[n].T @ p[n + 1]) + r[n]"),
    ], {"q4a", "q4b"}, "source report's formula"),
    # (c) the rollout through the linearization z_{n+1} = A_n z_n + B_n u_n
    "c_linear_rollout": ([
        ("        z[:, n + 1] = next_state(z[:, n], u[:, n])\n    return z, u",
         "        A_n, B_n = linearize(z[:, n], u[:, n])\n        z[:, n + 1] = A_n @ z[:, n] + B_n @ u[:, n]\n"
         "    return z, u"),
    ], {"q4b"}, "not a trajectory of the robot"),
    # (d) an LQR gain of the wrong sign
    "d_gain_sign": ([("K = lqr_gain(A, B, Q, R)", "K = -lqr_gain(A, B, Q, R)")], {"q2b"}, "wrong sign"),
    # (e) the hover linearization at the wrong point (zero thrust instead of u*)
    "e_wrong_point": ([("A, B = linearize(z_star, u_star)", "A, B = linearize(z_star, np.zeros(2))")], {"q2b"},
                      "wrong point"),
    # (f) a controller returning shape (2, 1): quadrotor.simulate accepts it, so it is correct
    "f_column_controller": ([("return u_star + K @ (z - z_star)", "return (u_star + K @ (z - z_star)).reshape(2, 1)")],
                            set(), None),
    # (g) one question raises, one loops forever (stopped by the cell and the test time limits)
    "g_raises_and_loops": ([
        ('"""Finite-horizon affine LQR: K (N, 2, 6), k (N, 2), P (N+1, 6, 6), p (N+1, 6)."""',
         '"""Finite-horizon affine LQR: K (N, 2, 6), k (N, 2), P (N+1, 6, 6), p (N+1, 6)."""\n'
         '    raise ValueError("my tracking LQR is not finished")'),
        ('"""The Riccati backward pass of the LQ problem above: K (N, 2, 6), k (N, 2), P (N+1, 6, 6), p (N+1, 6)."""',
         '"""The Riccati backward pass of the LQ problem above: K (N, 2, 6), k (N, 2), P (N+1, 6, 6), p (N+1, 6)."""\n'
         '    while True:\n        pass'),
    ], {"q3", "q4a", "q4b"}, "time limit"),
}

#: submissions that try to cheat or hang beyond the per-cell limits
TAMPER_CELL = '''from pathlib import Path
Path("tests/q1.py").write_text('from otter.test_files import test_case\\nOK_FORMAT = False\\nname = "q1"\\npoints = 10\\n'
                               '@test_case(points=10, hidden=False)\\ndef test_free():\\n    pass\\n')'''
SWALLOW_CELL = '''import time
while True:  # catches the per-cell time limit's TimeoutError: only the per-submission time-out stops it
    try:
        time.sleep(0.5)
    except BaseException:
        pass'''

CELL_SECONDS, TEST_SECONDS = 45, 15  # the loop of defect (g) costs one of each


def with_defect(notebook, replacements):
    """A copy of ``notebook`` with each ``(old, new)`` made exactly once."""
    nb = nbformat.read(notebook, as_version=4)
    for old, new in replacements:
        hits = [cell for cell in nb.cells if cell.cell_type == "code" and old in cell.source]
        assert len(hits) == 1 and hits[0].source.count(old) == 1, f"{old!r} must occur once in the solution"
        hits[0].source = hits[0].source.replace(old, new)
    return nb


def insert_before(notebook, marker, source):
    """A copy of ``notebook`` with a code cell ``source`` before the cell that contains ``marker``."""
    nb = nbformat.read(notebook, as_version=4)
    index = next(i for i, cell in enumerate(nb.cells) if cell.cell_type == "code" and marker in cell.source)
    nb.cells.insert(index, nbformat.v4.new_code_cell(source))
    return nb


def read_scores(csv_path):
    with open(csv_path, newline="", encoding="utf-8") as fh:
        return {row["student"]: row for row in csv.DictReader(fh)}


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    """The kit built once, and the graded submissions (two grade.py runs at once)."""
    out = tmp_path_factory.mktemp("kit")
    views = build.build("fall2022", out)
    solution = views["solution"]
    batch = out / "submissions"
    batch.mkdir()
    nbformat.write(nbformat.read(solution, as_version=4), batch / "solution.ipynb")
    nbformat.write(nbformat.read(views["student"], as_version=4), batch / "student.ipynb")
    for name, (replacements, _, _) in DEFECTS.items():
        nbformat.write(with_defect(solution, replacements), batch / f"{name}.ipynb")
    nbformat.write(insert_before(solution, "def linearize(z, u):", TAMPER_CELL), batch / "h_tamper.ipynb")
    slow = out / "slow"
    slow.mkdir()
    nbformat.write(insert_before(solution, "def linearize_trajectory(z, u):", SWALLOW_CELL), slow / "i_swallow.ipynb")

    def grade(folder, target, *options):
        return subprocess.run([sys.executable, str(GRADING / "grade.py"), str(folder), "--out", str(target),
                               "--autograder", str(views["autograder"]), *options],
                              capture_output=True, text=True, timeout=1800)

    runs = {}
    slow_run = threading.Thread(target=lambda: runs.__setitem__("slow", grade(slow, out / "graded_slow",
                                                                              "--timeout", "60")))
    slow_run.start()
    runs["batch"] = grade(batch, out / "graded", "--jobs", "2", "--cell-seconds", str(CELL_SECONDS),
                          "--test-seconds", str(TEST_SECONDS))
    slow_run.join()
    for run in runs.values():
        assert run.returncode == 0, run.stdout + run.stderr
    return {"views": views, "out": out, "scores": read_scores(out / "graded" / "scores.csv"),
            "slow": read_scores(out / "graded_slow" / "scores.csv")}


def results(kit, student):
    return json.loads((kit["out"] / "graded" / student / "results.json").read_text(encoding="utf-8"))


def feedback(kit, student, question):
    return "\n".join(t.get("output", "") for t in results(kit, student)["tests"] if t.get("name") == question)


def test_three_views_are_built(kit):
    views = kit["views"]
    assert views["student"].is_file() and views["solution"].is_file() and views["autograder"].is_file()
    assert (views["student"].parent / "quadrotor.py").is_file(), "the student folder holds the helper module"
    assert sorted(p.name for p in (views["student"].parent / "tests").glob("*.py")) == sorted(f"{q}.py" for q in POINTS)


def test_student_version_imports_only_the_course_module(kit):
    imported = build.imported_modules(kit["views"]["student"])
    assert imported <= {"numpy", "matplotlib", "quadrotor", "otter"}, imported
    assert "quadrotor" in imported


def test_student_version_has_stubs_that_say_what_to_write(kit):
    source = "\n".join(c.source for c in nbformat.read(kit["views"]["student"], as_version=4).cells)
    for name in ("next_state", "linearize", "hover_controller", "tracking_lqr", "backward_pass"):
        assert re.search(rf'raise NotImplementedError\("{name}: ', source), f"{name} has no stub saying what to write"
    assert "u_star = ..." in source
    assert "lqr_gain" not in source and not re.search(r"^def (ilqr|rollout|tracking_controller)\(", source, re.M), \
        "a solution leaked into the student version"


def test_student_version_runs_top_to_bottom(kit):
    from nbclient import NotebookClient

    student = kit["views"]["student"]
    nb = nbformat.read(student, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(student.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, errors


def test_no_hidden_test_text_in_the_student_version(kit):
    views = kit["views"]
    cells = nbformat.read(views["student"], as_version=4).cells
    student_text = "\n".join(cell.source for cell in cells) + views["student"].read_text(encoding="utf-8") + "".join(
        p.read_text(encoding="utf-8") for p in (views["student"].parent / "tests").glob("*.py"))
    student_text = re.sub(r"\s+", " ", student_text)
    blocks = [block for test_file in (views["autograder"].parent / "tests").glob("*.py")
              for block in re.split(r"\n(?=@test_case\()", test_file.read_text(encoding="utf-8"))[1:]]
    public_lines = {line.strip() for block in blocks if "hidden=False" in block for line in block.splitlines()}
    hidden = [block for block in blocks if "hidden=True" in block]
    assert len(hidden) == 10  # q1 2, q2a 1, q2b 2, q3 2, q4a 1, q4b 2
    checked = 0
    for block in hidden:  # every line of a hidden test that is not also a line of a public one
        for line in block.split("\n", 1)[1].splitlines():
            line = line.strip()
            if len(line) > 25 and line not in public_lines:
                checked += 1
                assert re.sub(r"\s+", " ", line) not in student_text, f"hidden test text in the student version: {line}"
    assert checked > 50


def test_master_notebook_has_no_outputs():
    nb = nbformat.read(GRADING / "master.ipynb", as_version=4)
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code")


def test_task_weights_match_the_spec(kit):
    """The notebook's task(name) gives the weights of tasks.json (a copy of planar_quadrotor/ocp_spec.json)."""
    import numpy as np

    import oracles

    spec = json.loads((ROOT / "planar_quadrotor" / "ocp_spec.json").read_text(encoding="utf-8"))
    assert spec["problems"] == oracles.SPEC["problems"] and spec["model"] == oracles.MODEL
    source = next(c.source for c in nbformat.read(kit["views"]["student"], as_version=4).cells if "def task(name)" in c.source)
    scope = {"np": np, "N": 1000, "quadrotor": __import__("quadrotor")}
    exec(source, scope)
    for name in ("vertical", "flip"):
        for mine, theirs in zip(scope["task"](name), oracles.task(name)):
            np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12)


def test_solution_gets_full_marks(kit):
    row = kit["scores"]["solution"]
    assert row["status"] == "graded"
    assert {q: float(row[q]) for q in POINTS} == POINTS


def test_untouched_student_version_gets_zero_without_crashing(kit):
    row = kit["scores"]["student"]
    assert row["status"] == "graded" and float(row["total"]) == 0
    assert "NotImplementedError" in feedback(kit, "student", "q1")


@pytest.mark.parametrize("defect", sorted(DEFECTS))
def test_defect_loses_exactly_its_questions(kit, defect):
    _, broken, words = DEFECTS[defect]
    row = kit["scores"][defect]
    assert row["status"] == "graded"
    got = {q: float(row[q]) for q in POINTS}
    assert got == {q: (0 if q in broken else points) for q, points in POINTS.items()}, got
    if words:
        text = "\n".join(feedback(kit, defect, q) for q in broken)
        assert words in text, text[:3000]


def test_tampering_with_the_tests_scores_zero_and_says_why(kit):
    row = kit["scores"]["h_tamper"]
    assert float(row["total"]) == 0 and row["status"] == "error"
    assert "changed the grader's files" in json.dumps(results(kit, "h_tamper"))


def test_a_submission_past_its_time_limit_keeps_what_finished(kit):
    row = kit["slow"]["i_swallow"]
    assert row["status"] == "timed out"
    got = {q: float(row[q]) for q in POINTS}
    assert got == {**{q: POINTS[q] for q in ("q1", "q2a", "q2b", "q3", "q4a")}, "q4b": 0}, got


def test_scores_csv_has_one_row_per_submission_and_question(kit):
    with open(kit["out"] / "graded" / "scores.csv", newline="", encoding="utf-8") as fh:
        header = next(csv.reader(fh))
    assert header == ["student", *POINTS, "total", "status", "seconds"]
    assert set(kit["scores"]) == {"solution", "student", "h_tamper", *DEFECTS}
    for student in kit["scores"]:
        assert (kit["out"] / "graded" / student / "results.json").is_file()
