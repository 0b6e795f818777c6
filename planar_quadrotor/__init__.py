"""planar_quadrotor: the implementation beneath the course's files.

The course's modules stay at the top, where a student reads and imports them:
``quadrotor`` (the model, simulation and animation: the one file that works alone),
``lqr`` and ``ilqr`` (thin: their code is this package's ``lqr`` and ``ilqr``) and the
editions' ``quadrotor_2024``, ``quadrotor_2025``.  This package's modules import each
other package-relatively, so no file in a user's folder can shadow them; its
``quadrotor`` runs the top-level ``quadrotor.py`` by its path (see that module).

Layers, each importing only from the layers above it in this list:

==============  ===========================================================
model           ``quadrotor`` (the course's file), ``checks``, ``compilation``, ``kkt``,
                ``trajectory_kernels`` (the robot along a trajectory, compiled)
riccati         ``lqr``
problem         ``ocp`` (model protocol, cost, problem, result), ``tasks``
solvers         ``sqp`` (interior point), ``ilqr`` (the course's iLQR and ``solve``)
control         ``estimator``, ``realtime`` (the compiled call), ``mpc``, ``replanning``
study           ``study``
presentation    ``analysis``, ``html_report``
editions        ``editions`` (and the top-level ``quadrotor_2024``, ``quadrotor_2025``)
==============  ===========================================================
"""
__version__ = "1.1.0"
__all__ = ["__version__"]
