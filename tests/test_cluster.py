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
    # the row run on the scheduler (its two seeds executed by the cluster's workers) reports what the
    # same row run serially by the script reports, seed by seed (the study's promise: all but timings)
    import json

    robustness = benchmark_script("robustness")
    row_name, seeds = "real-time MPC, 2025 robot", [0, 1]
    common = ["--seeds", str(len(seeds)), "--rows", row_name, "--no-bounds"]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        robustness.main(common + ["--scheduler", cluster.scheduler_address, "--output", str(tmp_path / "dask.json")])
        with distributed.Client(cluster) as client:
            executed = client.run(lambda dask_worker: dask_worker.state.executed_count)
    assert sum(executed.values()) == len(seeds)  # one flight a seed, and on the cluster's workers
    robustness.main(common + ["--output", str(tmp_path / "serial.json")])
    report, serial = (json.loads((tmp_path / f"{name}.json").read_text(encoding="utf-8")) for name in ("dask", "serial"))
    assert report["scheduler"] == cluster.scheduler_address and serial["scheduler"] is None
    assert list(report["controllers"]) == [row_name] and report["seeds"] == [seeds[0], seeds[-1]]
    row, expected = report["controllers"][row_name], serial["controllers"][row_name]
    assert row["seeds"] == len(seeds) and row["constrained"] is True
    assert row["per_seed"] == expected["per_seed"]  # success, lowest altitude, thrust range, check errors
    for key in ("success_rate", "checks_rate", "thrust_inside_rate", "above_floor_rate", "failed_seeds"):
        assert row[key] == expected[key], key
    success = row["per_seed"]["success"]
    assert len(success) == len(seeds) and row["success_rate"] == sum(success) / len(seeds)
    assert row["failed_seeds"] == [s for s, ok in zip(seeds, success) if not ok]
    assert sum(row["call_ms_histogram"]["counts"]) == sum(expected["call_ms_histogram"]["counts"])  # same calls
