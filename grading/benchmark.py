"""Time the grading of one submission on this machine: prints the median seconds per submission.

    python grading/benchmark.py [--runs 3] [--autograder ZIP] [--submission NOTEBOOK]

Grades the kit's solution notebook (the slowest honest submission: it runs every solve) ``--runs``
times, one after the other, each exactly as ``grading/grade.py`` grades a submission (``otter run`` in a
process of its own, with the time-limit plugin), and prints each time and the median.  Build the kit
first (``python grading/build.py``).
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import grade  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--autograder", type=Path)
    parser.add_argument("--submission", type=Path, help="default: the solution notebook build.py wrote")
    args = parser.parse_args(argv)
    autograder = grade.find_autograder(args.autograder)
    submission = args.submission or autograder.parent.parent / "solution" / "project1.ipynb"
    questions = grade.questions_of(autograder)
    seconds = []
    with tempfile.TemporaryDirectory(prefix="grading-benchmark-") as work:
        work = Path(work)
        with zipfile.ZipFile(autograder) as zf:
            zf.extract(grade.PLUGIN, work)
        for run in range(args.runs):
            status, results, took = grade.grade_one(f"run{run}", submission, autograder, work / "out", work, 1800, {})
            seconds.append(took)
            score = sum(grade.scores_of(results, questions).values())
            print(f"run {run + 1}: {took:.1f} s, {status}, score {score:g} / {sum(questions.values()):g}")
    print(f"median seconds per submission: {statistics.median(seconds):.1f} "
          f"({args.runs} runs, {os.cpu_count()} cores, Python {platform.python_version()})")


if __name__ == "__main__":
    main()
