"""Sweeps as tasks on Dask: one small runner every sweep (work–precision, convergence, calibration) uses.

Contract: :func:`run_tasks` applies a picklable top-level function to each task and returns
the results in input order. By default it starts a small ``dask.distributed`` LocalCluster
on this machine (two single-threaded worker processes) and closes it afterwards;
``scheduler=ADDRESS`` submits to an existing cluster instead; ``scheduler="serial"`` runs
the tasks in this process, one after the other (the reference a distributed sweep must
reproduce). No process pool of our own: Dask owns workers, retries and the dashboard.
A caller whose tasks come in rounds keeps one LocalCluster over all of them with
:class:`LocalClusterSession` (the calibration's Jacobians), passing its address as ``scheduler``.
"""
from __future__ import annotations

import os
import warnings
from typing import Any, Callable, Iterable, Sequence

from .progress import progress_bar

__all__ = ["run_tasks", "SERIAL", "DEFAULT_WORKERS", "worker_environment", "start_local_cluster", "dask_available",
           "LocalClusterSession"]

#: ``scheduler`` value that runs the tasks in the calling process, without Dask
SERIAL = "serial"
#: workers of the default LocalCluster: the machine has two cores shared with other work
DEFAULT_WORKERS = 2

#: environment the workers start with: one BLAS thread per process (the kernels are
#: single-threaded and multi-threaded OpenBLAS was 3–10× slower on the small dense systems)
_WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worker_environment() -> dict:
    """The environment variables :func:`run_tasks` gives LocalCluster workers.

    Returns
    -------
    dict
        Variable → value (a copy: callers may extend it).
    """
    return dict(_WORKER_ENV)


def dask_available() -> bool:
    """Whether ``dask.distributed`` can be imported (the bench and test extras install it).

    Returns
    -------
    bool
    """
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return False
    return True


def start_local_cluster(n_workers: int, dashboard_address=":0"):
    """A LocalCluster of ``n_workers`` single-threaded worker processes with :func:`worker_environment`.

    Workers inherit the parent's environment at spawn, so it is set for the spawn and
    restored after.

    Parameters
    ----------
    n_workers : int
        Worker processes.
    dashboard_address : str or None
        ``":0"`` a free port, None no dashboard.

    Returns
    -------
    dask.distributed.LocalCluster
        Running; the caller closes it.
    """
    from dask.distributed import LocalCluster

    saved = {k: os.environ.get(k) for k in _WORKER_ENV}
    os.environ.update(_WORKER_ENV)
    try:
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                            dashboard_address=dashboard_address, silence_logs=40)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class LocalClusterSession:
    """One LocalCluster kept over several :func:`run_tasks` calls, started on first use.

    Starting two worker processes (and loading the numba cache in each) takes a few seconds:
    a caller that submits in rounds (the calibration: one Jacobian per iteration) would pay
    that every round with a cluster per call.

    Parameters
    ----------
    n_workers : int
        Worker processes of the cluster.
    """

    def __init__(self, n_workers: int = DEFAULT_WORKERS):
        self.n_workers = n_workers
        self._cluster = None

    @property
    def started(self) -> bool:
        """Whether the cluster is running."""
        return self._cluster is not None

    def address(self) -> str:
        """The scheduler address, the cluster started now if it is not running (no dashboard).

        Returns
        -------
        str
            An address :func:`run_tasks` takes as ``scheduler``.
        """
        if self._cluster is None:
            with warnings.catch_warnings():
                # "Port 8787 is already in use": another cluster on the machine; a free port is taken
                warnings.simplefilter("ignore", UserWarning)
                self._cluster = start_local_cluster(self.n_workers, dashboard_address=None)
        return self._cluster.scheduler_address

    def close(self) -> None:
        """Close the cluster if it runs (idempotent)."""
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


def run_tasks(fn: Callable[[Any], Any], tasks: Iterable[Any], scheduler: str | None = None, progress: bool = True,
              on_result: Callable[[int, Any], None] | None = None, n_workers: int = DEFAULT_WORKERS,
              description: str = "tasks") -> list:
    """Apply ``fn`` to every task, on Dask, and return the results in the tasks' order.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled to the workers) of one argument.
    tasks : iterable
        Picklable arguments, one per task.
    scheduler : str, optional
        ``None``: a LocalCluster of ``n_workers`` single-threaded processes, started here and
        closed on return. An address (``tcp://host:8786``, or a scheduler-file path ending in
        ``.json``): an existing cluster, left running. ``"serial"``: no Dask, this process.
    progress : bool
        A tqdm bar over finished tasks.
    on_result : callable, optional
        ``on_result(index, result)``, called in this process as each task finishes (in
        completion order): the place to write finished points to disk so an interrupted
        sweep keeps them.
    n_workers : int
        Worker processes of the default LocalCluster.
    description : str
        Label of the progress bar.

    Returns
    -------
    list
        ``[fn(task) for task in tasks]``, whatever order the workers finished in.

    Raises
    ------
    ValueError
        ``n_workers`` below 1, or ``scheduler`` given as something other than a string.
    Exception
        The first exception a task raised, re-raised here after the remaining tasks are
        cancelled (the results already passed to ``on_result`` are kept by the caller).
    """
    tasks = list(tasks)
    if scheduler is not None and not isinstance(scheduler, str):
        raise ValueError(f"scheduler = {scheduler!r} is not allowed: None (a LocalCluster), 'serial', or a scheduler address")
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise ValueError(f"n_workers = {n_workers!r} is not allowed: an integer ≥ 1")
    if scheduler == SERIAL:
        return _run_serial(fn, tasks, progress, on_result, description)
    return _run_dask(fn, tasks, scheduler, progress, on_result, n_workers, description)


def _run_serial(fn, tasks: Sequence, progress: bool, on_result, description: str) -> list:
    bar = progress_bar(progress, total=len(tasks), desc=description, unit="task")
    out = []
    try:
        for i, task in enumerate(tasks):
            result = fn(task)
            out.append(result)
            if on_result is not None:
                on_result(i, result)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return out


def _run_dask(fn, tasks: Sequence, scheduler: str | None, progress: bool, on_result, n_workers: int, description: str) -> list:
    try:
        from dask.distributed import Client, as_completed
    except ModuleNotFoundError as exc:  # pragma: no cover - dask is in the bench and test extras
        raise ValueError("scheduler: dask.distributed is not installed; pip install 'macromol[bench]' "
                         "or pass scheduler='serial' (--scheduler serial)") from exc
    if not tasks:
        return []
    cluster = None
    if scheduler is None:
        # dashboard on a free port (":0"): 8787 may be taken by another sweep on the machine
        cluster = start_local_cluster(n_workers, dashboard_address=":0")
        client = Client(cluster)
    elif scheduler.endswith(".json"):
        client = Client(scheduler_file=scheduler)
    else:
        client = Client(scheduler)
    bar = progress_bar(progress, total=len(tasks), desc=description, unit="task")
    try:
        # pure=False: a task is a measurement (timings differ between calls), never deduplicated
        futures = [client.submit(fn, task, pure=False) for task in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(tasks)
        for future in as_completed(futures):
            i = index[future.key]
            try:
                out[i] = future.result()
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
            future.release()
            if on_result is not None:
                on_result(i, out[i])
            if bar is not None:
                bar.update(1)
        return out
    finally:
        if bar is not None:
            bar.close()
        client.close()
        if cluster is not None:
            cluster.close()
