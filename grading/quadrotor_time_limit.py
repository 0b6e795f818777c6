"""An Otter plugin: a time limit on every cell and every test case, and a check that the tests stay unchanged.

Otter runs a submission top to bottom in one kernel and then its tests; it has no time limit of its
own outside Docker.  This plugin (listed under ``plugins:`` in the master notebook's assignment
config, shipped at the root of the autograder zip by ``grading/build.py``) adds, inside the kernel:

* **per cell**: every cell of the submission runs under ``cell_seconds`` (SIGALRM); a cell that takes
  longer is stopped with ``TimeoutError`` and the next cells still run (otter runs with errors
  allowed), so a question that loops forever loses its own points only;
* **per test case**: every otter test case runs under ``test_seconds``; one that calls a student
  function that never returns fails with ``TimeoutError`` in its feedback, the others still run;
* **the tests cannot be changed**: the otter process (not the kernel) hashes the test files and the
  grader's oracle files before the submission runs and again after grading; if the submission
  changed any of them, grading stops with an ``OtterRuntimeError`` and a score of 0 (the message
  says why).

The limits may be overridden for one grading run with the environment variables
``QUADROTOR_CELL_SECONDS`` and ``QUADROTOR_TEST_SECONDS`` (``grading/grade.py`` passes them on).
The outer limit, one per submission, is ``grading/grade.py``'s: each submission runs in its own
process, which is killed when it exceeds ``--timeout``; with ``QUADROTOR_PARTIAL`` set to a path, the
kernel writes there after every cell the questions graded so far, which grade.py then reports.
"""
from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

import nbformat
from otter.plugins import AbstractOtterPlugin
from otter.run.run_autograder.utils import OtterRuntimeError

#: A student's check cell, ``grader.check("q1")``: in grading, otter runs no ``grader`` (its name is not
#: defined there) and checks every question at the end; the plugin checks it here instead, as otter's own
#: check cells do, so that the questions before a submission's time-out are graded (``QUADROTOR_PARTIAL``).
CHECK_CELL = re.compile(r"""\A\s*grader\.check\(\s*["'](\w+)["']\s*\)\s*\Z""")
CHECK_SOURCE = ('from otter.execute import Checker as _tl_Checker\n'
                '_tl_Checker.check_if_not_already_checked("./tests/{question}.py", globals())')

#: Files of the autograder whose content the submission must not change (besides ``tests/*.py``).
GUARDED = ("oracles.py", "optima.json", "tasks.json", "quadrotor.py", "quadrotor_2025.py")

HOOK = '''\
# inserted by the grader (quadrotor_time_limit): time limits per cell and per test case
import os as _tl_os, re as _tl_re, signal as _tl_signal

_TL_CELL = float(_tl_os.environ.get("QUADROTOR_CELL_SECONDS", {cell_seconds!r}))
_TL_TEST = float(_tl_os.environ.get("QUADROTOR_TEST_SECONDS", {test_seconds!r}))
_TL_NOW = [0.0]


def _tl_alarm(signum, frame):
    raise TimeoutError(f"stopped by the grader's time limit of {{_TL_NOW[0]:g}} s")


_tl_signal.signal(_tl_signal.SIGALRM, _tl_alarm)
_TL_GRADER = _tl_re.compile(r"(Checker\\.check_if_not_already_checked|^\\s*[\\w.]+(\\(\\))?\\.check\\()", _tl_re.M)


def _tl_pre(info):
    # otter's own check cells and its final export cell run test cases, which have their own limit
    if _TL_GRADER.search(info.raw_cell or ""):
        return
    _TL_NOW[0] = _TL_CELL
    _tl_signal.setitimer(_tl_signal.ITIMER_REAL, _TL_CELL)


def _tl_post(result):
    _tl_signal.setitimer(_tl_signal.ITIMER_REAL, 0)
    partial = _tl_os.environ.get("QUADROTOR_PARTIAL")
    if partial:  # what is graded so far, for grade.py if the whole submission runs out of time
        import json as _tl_json
        from otter.execute import Checker as _tl_Checker
        done = {{tf.name: {{"score": tf.score, "possible": tf.possible, "output": tf.summary()}}
                for tf in _tl_Checker.get_results()}}
        with open(partial, "w", encoding="utf-8") as _tl_file:
            _tl_json.dump(done, _tl_file)


get_ipython().events.register("pre_run_cell", _tl_pre)
get_ipython().events.register("post_run_cell", _tl_post)

from otter.test_files import exception_test as _tl_exception_test


def _tl_call_func(self, global_environment):
    # otter's test_case.call_func with a time limit; the test function is called from this frame, as in
    # otter's own, so that otter's feedback still quotes the failing line of the test
    names = self._get_func_params()
    arguments = {{name: (global_environment if name == "env" else global_environment.get(name, None)) for name in names}}
    _TL_NOW[0] = _TL_TEST
    _tl_signal.setitimer(_tl_signal.ITIMER_REAL, _TL_TEST)
    try:
        self.test_func(**arguments)
    finally:
        _tl_signal.setitimer(_tl_signal.ITIMER_REAL, 0)


_tl_exception_test.test_case.call_func = _tl_call_func
'''


def _digest(folder):
    """SHA-256 of the test files and the guarded files under ``folder`` (a submission's directory)."""
    folder = Path(folder)
    names = sorted(str(p.relative_to(folder)) for p in (folder / "tests").glob("*.py"))
    names += [name for name in GUARDED if (folder / name).is_file()]
    return {name: hashlib.sha256((folder / name).read_bytes()).hexdigest() for name in names}


class TimeLimit(AbstractOtterPlugin):
    """Time limits per cell and per test case, and unchanged tests (see the module docstring)."""

    def _seconds(self, key, default):
        value = float((self.plugin_config or {}).get(key, default))
        if not value > 0:
            raise ValueError(f"{key} must be a positive number of seconds, got {value}")
        return value

    def during_assign(self, assignment):  # nothing to do while assigning; the import itself is the check
        return None

    def before_execution(self, submission):
        self._folder = os.getcwd()  # otter grades from the submission's directory
        self._before = _digest(self._folder)
        if isinstance(submission, str):  # a script: prepend the hook as code
            return self._hook() + "\n" + submission
        for cell in submission.cells:  # grade each question where the student checks it (as otter's own
            check = CHECK_CELL.match(cell.source) if cell.cell_type == "code" else None  # check cells do)
            if check:
                cell.source = CHECK_SOURCE.format(question=check.group(1))
        submission.cells.insert(0, nbformat.v4.new_code_cell(self._hook()))
        submission.metadata.setdefault("kernelspec", {})["name"] = "python3"  # never a kernel of the submission's choice
        return submission

    def _hook(self):
        return HOOK.format(cell_seconds=self._seconds("cell_seconds", 120),
                           test_seconds=self._seconds("test_seconds", 60))

    def after_grading(self, results):
        after = _digest(self._folder)
        changed = sorted(name for name in set(self._before) | set(after) if self._before.get(name) != after.get(name))
        if changed:
            raise OtterRuntimeError("the submission changed the grader's files while it ran: " + ", ".join(changed)
                                    + "; it is not graded")
