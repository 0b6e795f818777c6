"""A robustness study on a real cluster engine: dask.distributed's ``LocalCluster`` with worker processes.

The README's three lines for a user with a cluster, run here on a local one: the study's results equal
the serial run's, seed by seed.  (dask is the optional extra ``cluster``; requirements.txt installs it
for the tests.)
"""
from __future__ import annotations

import numpy as np
import pytest

import ilqr
import quadrotor
from planar_quadrotor import study

distributed = pytest.importorskip("distributed")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_study_on_a_local_dask_cluster_equals_the_serial_one_seed_by_seed():
    model = quadrotor.model(dt=0.04)
    cost = ilqr.flip_cost(model)
    plan = ilqr.solve(np.zeros(6), cost=cost, max_iterations=60)
    factory, checks, seeds = study.policy_factory(plan), study.task_checks(cost), [0, 1, 2, 3]
    serial = study.robustness_study(factory, seeds, checks, keep_trajectories=True)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            clustered = study.robustness_study(factory, seeds, checks, keep_trajectories=True,
                                               executor=client.get_executor())
            workers = client.run(lambda: __import__("os").getpid())
    assert len(set(workers.values())) == 2  # two worker processes, not threads of this one
    assert clustered.seeds == serial.seeds
    np.testing.assert_array_equal(clustered.success, serial.success)
    for name in serial.errors:
        for metric, values in serial.errors[name].items():
            np.testing.assert_array_equal(clustered.errors[name][metric], values)
    for (_, z_c, u_c), (_, z_s, u_s) in zip(clustered.trajectories, serial.trajectories):
        np.testing.assert_array_equal(z_c, z_s)
        np.testing.assert_array_equal(u_c, u_s)
    assert clustered.step_times.shape == serial.step_times.shape == (4, 250)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_the_robustness_script_runs_a_row_on_a_dask_scheduler(benchmark_script, tmp_path):
    import json

    robustness = benchmark_script("robustness")
    output = tmp_path / "report.json"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        robustness.main(["--seeds", "2", "--rows", "real-time MPC, 2025 robot", "--no-bounds",
                         "--scheduler", cluster.scheduler_address, "--output", str(output)])
    report = json.loads(output.read_text(encoding="utf-8"))
    assert report["scheduler"] == cluster.scheduler_address
    row = report["controllers"]["real-time MPC, 2025 robot"]
    assert row["seeds"] == 2 and len(row["per_seed"]["success"]) == 2
