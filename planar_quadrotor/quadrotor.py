"""The course's ``quadrotor.py``, loaded from the file beside this package.

The model, the simulation and the animation are written once, in the top-level
``quadrotor.py`` that a student reads, imports as ``import quadrotor`` and may copy
alone into a folder.  The package needs the same code, but must not ask for it by
that name: a handout's own ``quadrotor.py`` in the student's folder would come first
on ``sys.path``.  So this module runs that file by its path, which is beside the
package in every layout (a checkout, a ZIP extraction, the sdist, the wheel and an
editable install).  The result is the module ``planar_quadrotor.quadrotor``; models
are checked by the parameters they declare (``quadrotor.quadrotor_parameters``), so
a model made by ``import quadrotor`` works with the package as well.
"""
import importlib.util
import sys
from pathlib import Path

PATH = Path(__file__).resolve().parent.parent / "quadrotor.py"

_spec = importlib.util.spec_from_file_location(__name__, PATH)
if _spec is None or not PATH.is_file():
    raise ImportError(f"planar_quadrotor needs the course's quadrotor.py beside it, at {PATH}")
_module = importlib.util.module_from_spec(_spec)
sys.modules[__name__] = _module  # the import of planar_quadrotor.quadrotor gives the course file's module
_spec.loader.exec_module(_module)
