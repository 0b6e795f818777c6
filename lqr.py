"""The course's ``lqr``: Riccati recursions for hover (infinite horizon) and tracking (finite horizon).

    import lqr
    K, P = lqr.infinite_horizon_lqr(A, B, Q, R)
    controller = lqr.hover_controller(0.0, 0.0)

The code, with the mathematics in its docstring, is in ``planar_quadrotor/lqr.py``.
"""
from planar_quadrotor import lqr as _code
from planar_quadrotor.lqr import *  # noqa: F401,F403  (the course's names)

__all__ = _code.__all__


def __getattr__(name):
    return getattr(_code, name)
