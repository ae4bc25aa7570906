"""The Dask task runner: input order, serial equivalence of a real tiny sweep, errors that name the value."""
from __future__ import annotations

import pytest

from macromol.sweeps import SERIAL, run_tasks

distributed = pytest.importorskip("dask.distributed")

#: the tiny sweep case: the reversed schedule shrunk to a few hundredths of a degree on 16
TINY = ("load.angles_deg=[0.02,-0.012,0.006]", "grips.backlash_deg=0.01", "output.sample_angle_deg=0.001")


def square_after(task):
    """A picklable task whose finishing order differs from its input order (later tasks finish first)."""
    import time

    value, delay = task
    time.sleep(delay)
    return value * value


def fail_on_three(value):
    if value == 3:
        raise ArithmeticError(f"task {value} failed on purpose")
    return value


def _tiny_specs(folder):
    from macromol.benchmarks.work_precision import PointSpec

    return [PointSpec("reversed-torsion", "16", TINY, "numba-hht", "tol", tol, {}, repeats=1, folder=str(folder))
            for tol in (1e-3, 1e-5)]


def test_serial_keeps_the_input_order_and_reports_each_result():
    seen = []
    out = run_tasks(square_after, [(v, 0.0) for v in range(5)], scheduler=SERIAL, progress=False,
                    on_result=lambda i, r: seen.append((i, r)))
    assert out == [0, 1, 4, 9, 16]
    assert seen == [(i, i * i) for i in range(5)]


@pytest.mark.parametrize("kwargs,needle", [({"scheduler": 3}, "scheduler = 3"), ({"n_workers": 0}, "n_workers = 0"),
                                           ({"n_workers": True}, "n_workers = True")])
def test_bad_arguments_name_the_value(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        run_tasks(square_after, [(1, 0.0)], progress=False, **kwargs)


def test_default_local_cluster_returns_input_order_and_propagates_failures():
    # the first task sleeps longest, so completion order is not input order
    tasks = [(v, 0.6 - 0.15 * v) for v in range(4)]
    finished = []
    out = run_tasks(square_after, tasks, progress=False, n_workers=2, on_result=lambda i, r: finished.append(i))
    assert out == [0, 1, 4, 9]
    assert sorted(finished) == [0, 1, 2, 3]
    with pytest.raises(ArithmeticError, match="task 3 failed"):
        run_tasks(fail_on_three, range(5), progress=False, n_workers=2)


def test_a_tiny_work_precision_sweep_on_a_cluster_equals_the_serial_one(tmp_path):
    """Real runs (HHT at two tolerances) through an existing cluster's address and serially: same results."""
    import pandas as pd

    from macromol.benchmarks.work_precision import measure_point

    serial = run_tasks(measure_point, _tiny_specs(tmp_path / "serial"), scheduler=SERIAL, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0", silence_logs=40) as cluster:
        remote = run_tasks(measure_point, _tiny_specs(tmp_path / "dask"), scheduler=cluster.scheduler_address, progress=False)
    assert [r["setting"] for r in remote] == ["tol=0.001", "tol=1e-05"]
    for a, b in zip(serial, remote):
        assert a["status"] == b["status"] == "completed"
        assert (a["steps"], a["force_evaluations"], a["simulated_s"]) == (b["steps"], b["force_evaluations"], b["simulated_s"])
        sa, sb = pd.read_parquet(a["samples"]), pd.read_parquet(b["samples"])
        pd.testing.assert_frame_equal(sa, sb, check_exact=True)
    assert serial[0]["steps"] < serial[1]["steps"]  # the two settings really differ
