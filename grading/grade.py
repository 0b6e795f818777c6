"""Grade a folder of submissions with the kit's autograder: one CSV of scores, one results.json per submission.

    python grading/grade.py SUBMISSIONS_DIR --out OUT [--autograder ZIP] [--timeout 900] [--jobs 1]

A submission is a notebook ``SUBMISSIONS_DIR/<student>.ipynb`` or a folder ``SUBMISSIONS_DIR/<student>/``
holding one notebook.  Each is graded by ``otter run`` in a process of its own (its own session, so a
time-out kills the kernel too), with the time-limit plugin of the autograder zip on the path:

* every cell runs under the zip's per-cell limit and every test case under its per-test limit
  (``quadrotor_time_limit.py``; ``--cell-seconds``, ``--test-seconds`` override them), so a question
  that loops forever loses its own points and the others are graded;
* ``--timeout`` bounds the whole submission; on a time-out the questions already checked in the
  kernel are reported (the kernel writes them after every cell) and the others score 0;
* the tests come from the zip, never from the submission, and the plugin stops grading (score 0, with
  the reason) if the submission changed them while it ran.

Writes ``OUT/<student>/results.json`` (Gradescope's format; on a time-out one in the same format built
from what was graded) and ``OUT/scores.csv``: one row per student, one column per question, the total
and a status (``graded``, ``timed out``, ``error``).  The autograder defaults to the one
``grading/build.py`` wrote into ``grading/dist/fall2022/autograder``.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import csv
import glob
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PLUGIN = "quadrotor_time_limit.py"


def find_autograder(path=None):
    """The autograder zip: ``path``, or the one build.py wrote for the Fall 2022 edition."""
    if path is not None:
        return Path(path).resolve()
    found = sorted(glob.glob(str(HERE / "dist" / "fall2022" / "autograder" / "*.zip")))
    if not found:
        raise SystemExit("no autograder zip: run `python grading/build.py` first or pass --autograder ZIP")
    return Path(found[-1]).resolve()


def find_submissions(folder):
    """``{student: notebook}`` for ``folder/<student>.ipynb`` and ``folder/<student>/<one>.ipynb``."""
    folder = Path(folder)
    found = {}
    for entry in sorted(folder.iterdir()):
        if entry.is_file() and entry.suffix == ".ipynb":
            found[entry.stem] = entry
        elif entry.is_dir() and not entry.name.startswith("."):
            notebooks = sorted(p for p in entry.glob("*.ipynb") if not p.name.startswith("."))
            if len(notebooks) == 1:
                found[entry.name] = notebooks[0]
            else:
                print(f"{entry}: {len(notebooks)} notebooks, expected one; skipped", file=sys.stderr)
    return found


def questions_of(autograder):
    """``{question: points}`` of the zip's tests, in the order of the tests' names."""
    points = {}
    with zipfile.ZipFile(autograder) as zf:
        for name in sorted(n for n in zf.namelist() if n.startswith("tests/") and n.endswith(".py")):
            scope = {}
            exec(compile(zf.read(name).decode("utf-8"), name, "exec"), scope)
            total = scope.get("points")
            if total is None:
                total = sum(v.points or 0 for v in scope.values() if type(v).__name__ == "test_case")
            points[scope["name"]] = float(total)
    return points


def grade_one(student, notebook, autograder, out, plugin_dir, timeout, env_extra):
    """Grade one submission in its own process; returns ``(status, results, seconds)``."""
    target = out / student
    target.mkdir(parents=True, exist_ok=True)
    results_path = target / "results.json"
    results_path.unlink(missing_ok=True)
    partial = target / "partial.json"
    partial.unlink(missing_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")]),
               QUADROTOR_PARTIAL=str(partial), **env_extra)
    command = [sys.executable, "-m", "otter", "run", "-a", str(autograder), "-o", str(target), "--no-logo",
               str(notebook.resolve())]
    started = time.perf_counter()
    with open(target / "otter_run.log", "w", encoding="utf-8") as log:
        process = subprocess.Popen(command, cwd=target, env=env, stdout=log, stderr=subprocess.STDOUT,
                                   start_new_session=True)
        try:
            process.wait(timeout=timeout)
            timed_out = False
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)  # otter and its kernel: the session this process leads
            process.wait()
            timed_out = True
    seconds = time.perf_counter() - started
    if timed_out:
        done = json.loads(partial.read_text(encoding="utf-8")) if partial.exists() else {}
        results = {"score": sum(q["score"] for q in done.values()),
                   "output": f"The submission did not finish within {timeout:g} s and was stopped; the questions "
                             "checked before then are graded, the others score 0.",
                   "tests": [{"name": name, "score": q["score"], "max_score": q["possible"], "output": q["output"]}
                             for name, q in done.items()]}
        results_path.write_text(json.dumps(results, indent=4), encoding="utf-8")
        return "timed out", results, seconds
    if results_path.exists():
        results = json.loads(results_path.read_text(encoding="utf-8"))
        return ("graded" if process.returncode == 0 else "error"), results, seconds
    log = (target / "otter_run.log").read_text(encoding="utf-8", errors="replace")
    reason = next((line for line in reversed(log.splitlines()) if "Error" in line), "otter run failed")
    results = {"score": 0, "tests": [{"name": "Autograder Error", "score": 0,
                                      "output": f"Otter encountered an error when grading this submission:\n\n{reason}"}]}
    results_path.write_text(json.dumps(results, indent=4), encoding="utf-8")
    return "error", results, seconds


def scores_of(results, questions):
    """``{question: score}`` from a results.json (a question it does not list scores 0)."""
    scores = dict.fromkeys(questions, 0.0)
    for test in results.get("tests", []):
        if test.get("name") in scores and test.get("score") is not None:
            scores[test["name"]] = float(test["score"])
    return scores


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("submissions", type=Path, help="folder of submissions")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--autograder", type=Path, help="autograder zip (default: grading/dist's Fall 2022 one)")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per submission (default 900)")
    parser.add_argument("--jobs", type=int, default=1, help="submissions graded at once (default 1)")
    parser.add_argument("--cell-seconds", type=float, help="override the zip's time limit per cell")
    parser.add_argument("--test-seconds", type=float, help="override the zip's time limit per test case")
    args = parser.parse_args(argv)
    autograder = find_autograder(args.autograder)
    submissions = find_submissions(args.submissions)
    if not submissions:
        raise SystemExit(f"no submissions in {args.submissions}")
    questions = questions_of(autograder)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    env_extra = {}
    if args.cell_seconds:
        env_extra["QUADROTOR_CELL_SECONDS"] = str(args.cell_seconds)
    if args.test_seconds:
        env_extra["QUADROTOR_TEST_SECONDS"] = str(args.test_seconds)
    with tempfile.TemporaryDirectory(prefix="grade-plugin-") as plugin_dir:
        with zipfile.ZipFile(autograder) as zf:
            if PLUGIN not in zf.namelist():
                raise SystemExit(f"{autograder} has no {PLUGIN}: build it with grading/build.py")
            zf.extract(PLUGIN, plugin_dir)
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = {student: pool.submit(grade_one, student, notebook, autograder, out, Path(plugin_dir),
                                            args.timeout, env_extra)
                       for student, notebook in submissions.items()}
            rows = []
            for student, future in futures.items():
                status, results, seconds = future.result()
                scores = scores_of(results, questions)
                rows.append({"student": student, **scores, "total": sum(scores.values()), "status": status,
                             "seconds": round(seconds, 1)})
                print(f"{student}: {sum(scores.values()):g} / {sum(questions.values()):g} ({status}, {seconds:.0f} s)")
    with open(out / "scores.csv", "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=["student", *questions, "total", "status", "seconds"])
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {out / 'scores.csv'}")


if __name__ == "__main__":
    main()
