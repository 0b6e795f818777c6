"""The NumPy form of a planar quadrotor model: the oracle side of every compiled trajectory kernel.

``ocp.Problem`` evaluates a model that declares itself a planar quadrotor with
``planar_quadrotor.trajectory_kernels``; the same model behind :func:`numpy_form` declares nothing, so
the problem takes its NumPy path (the model's ``step``, ``step_batch``, ``linearize`` and
``second_order``, which any other model takes too).  :func:`largest_step` is the NumPy form of the
interior point's fraction to the boundary (``trajectory_kernels.largest_step``, which ``sqp`` calls).
"""
from __future__ import annotations

import numpy as np

from planar_quadrotor import ocp, quadrotor


def numpy_form(model):
    """``model`` as an ``ocp.Model`` of its own methods (no ``quadrotor_parameters``); other models as they are."""
    if quadrotor.quadrotor_parameters(model) is None:
        return model
    return ocp.Model(step=model.step, linearize=model.linearize, step_batch=model.step_batch,
                     second_order=model.second_order, dt=model.dt, u_hover=model.u_hover)


def largest_step(s, ds, tau):
    """The largest ``alpha <= 1`` with ``s + alpha ds >= (1 - tau) s``, as sqp wrote it in NumPy."""
    shrinking = ds < 0
    if not shrinking.any():
        return 1.0
    with np.errstate(over="ignore", invalid="ignore"):
        return float(min(1.0, (-tau * s[shrinking] / ds[shrinking]).min()))
