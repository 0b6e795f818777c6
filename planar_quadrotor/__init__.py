"""planar_quadrotor: the implementation beneath the course's files.

The course's modules stay at the top, where a student reads and imports them:
``quadrotor`` (the model, simulation and animation), ``lqr`` (the Riccati
recursions), ``ilqr`` (the course's iLQR and ``solve``) and the editions'
``quadrotor_2024``, ``quadrotor_2025``.  They import this package, never the
other way round; its modules import each other package-relatively, so no file in
a user's folder can shadow them (:mod:`planar_quadrotor.course_files` says how
the package holds the course's own files).

Layers, each importing only from the layers above it in this list:

==============  ===========================================================
model           ``quadrotor`` (the course's file), ``checks``, ``kkt``
riccati         ``lqr`` (the course's file)
problem         ``ocp`` (model protocol, cost, problem, result), ``tasks``
solvers         ``sqp`` (interior point), ``ilqr`` (the course's file)
control         ``estimator``, ``realtime`` (the compiled call), ``mpc``, ``replanning``
study           ``study``
presentation    ``analysis``, ``html_report``
editions        ``editions`` (and the top-level ``quadrotor_2024``, ``quadrotor_2025``)
==============  ===========================================================
"""
from . import course_files

__version__ = "1.1.0"

course_files.install()
