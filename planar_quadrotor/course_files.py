"""The course's files: one source, installed twice, one module.

``quadrotor.py``, ``lqr.py`` and ``ilqr.py`` are the files a student of the course
reads and imports by their top-level names.  The package needs their code too, and
must not look it up by those names: a handout's own ``quadrotor.py`` in the
student's folder comes first on ``sys.path`` and would be taken instead.  So each
is installed twice from one source: at the top (``import quadrotor``) and inside
the package (``planar_quadrotor.quadrotor``, which no file in a user's folder can
shadow; in the repository a symbolic link to the top-level file).

:class:`CourseFileFinder` makes the two names one module whenever they would load
the same file (the same bytes), whichever is imported first, so that a student's
``quadrotor.model()`` is the very class the solvers check against.  When the
top-level name is another file (the handout's ``quadrotor.py``), the two stay apart
and the package uses its own copy.
"""
from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys

NAMES = ("quadrotor", "lqr", "ilqr")
PACKAGE = __name__.rpartition(".")[0]


def twin(fullname):
    """The other name of a course file's module (``"quadrotor"`` <-> ``"planar_quadrotor.quadrotor"``),
    or None for any other module."""
    if fullname in NAMES:
        return f"{PACKAGE}.{fullname}"
    package, _, name = fullname.rpartition(".")
    return name if package == PACKAGE and name in NAMES else None


def same_source(a, b):
    """Whether the files ``a`` and ``b`` (paths, or None) hold the same bytes."""
    if not (a and b and os.path.isfile(a) and os.path.isfile(b)):
        return False
    if os.path.samefile(a, b):
        return True
    with open(a, "rb") as fa, open(b, "rb") as fb:
        return fa.read() == fb.read()


class CourseFileFinder(importlib.abc.MetaPathFinder):
    """Finds a course file's module under its second name as the module already loaded under the
    first, when both names resolve to the same source (see the module docstring)."""

    def find_spec(self, fullname, path=None, target=None):
        other = twin(fullname)
        loaded = sys.modules.get(other) if other else None
        if loaded is None:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or not same_source(spec.origin, getattr(loaded, "__file__", None)):
            return None
        return importlib.util.spec_from_loader(fullname, AlreadyLoaded(loaded))


class AlreadyLoaded(importlib.abc.Loader):
    """The loader that gives a module already loaded (under its other name), unchanged."""

    def __init__(self, module):
        self.module = module
        self.spec = module.__spec__

    def create_module(self, spec):
        return self.module

    def exec_module(self, module):
        module.__spec__ = self.spec  # the import system set the alias's spec: the module keeps its own


def install():
    """Put :class:`CourseFileFinder` first on ``sys.meta_path`` (once)."""
    if not any(isinstance(finder, CourseFileFinder) for finder in sys.meta_path):
        sys.meta_path.insert(0, CourseFileFinder())
