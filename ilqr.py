"""The course's ``ilqr``: iterative LQR and ``solve``, the one entry point of the solvers.

    import ilqr
    result = ilqr.solve(np.zeros(6), cost=ilqr.flip_cost())   # result.z, result.u, result.K, result.k

The code, with the algorithm step by step in its docstring, is in ``planar_quadrotor/ilqr.py``.
"""
from planar_quadrotor import ilqr as _code
from planar_quadrotor.ilqr import *  # noqa: F401,F403  (the course's names)

__all__ = _code.__all__


def __getattr__(name):
    return getattr(_code, name)
