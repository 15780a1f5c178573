"""Mapping a picklable function over tasks: in this process, on local spawn processes, or on a
Dask cluster, each result as soon as its task finishes (a caller that needs an order sorts).

    for result in map_tasks(function, tasks, jobs, scheduler, on_failure): ...

`scheduler`: a Dask scheduler's address (e.g. "tcp://10.0.0.5:8786") or "local" (a LocalCluster
of `jobs` single-threaded worker processes); every worker must have this project installed. A
caller that stops (Ctrl-C, SIGTERM, an exception, leaving the loop) stops the workers too: the
local processes are terminated, the LocalCluster closed. Used by the campaign
(`biped_cosim.app.campaign`) and the Poincare analysis (`biped_cosim.analysis.poincare`).
"""

from __future__ import annotations

from contextlib import closing
from typing import Any, Callable, Iterable, Iterator


class ClusterError(RuntimeError):
    """Dask is not installed or its scheduler cannot be reached (the message says which)."""


def map_tasks(function: Callable[[Any], Any], tasks: Iterable, jobs: int = 1,
              scheduler: str | None = None,
              on_failure: Callable[[Any, Exception], Any] | None = None) -> Iterator:
    """function(task) for every task, yielded as each finishes: here (jobs <= 1), on `jobs`
    spawned processes, or on the Dask cluster `scheduler`. A task whose call raised, or whose
    worker died, yields on_failure(task, error); without on_failure the error is raised.
    Raises ClusterError (no Dask, or its scheduler unreachable) before any task runs."""
    tasks = list(tasks)
    if scheduler:
        outcomes = _on_dask(function, tasks, jobs, scheduler)
    elif jobs > 1:
        outcomes = _on_processes(function, tasks, jobs)
    else:
        outcomes = ((task, *_call(function, task)) for task in tasks)
    with closing(outcomes):  # a caller that stops closes the workers now, not at garbage time
        for task, result, error in outcomes:
            if error is None:
                yield result
            elif on_failure is None:
                raise error
            else:
                yield on_failure(task, error)


def _call(function, task) -> tuple[Any, Exception | None]:
    """(function(task), None), or (None, the exception it raised)."""
    try:
        return function(task), None
    except Exception as error:  # noqa: BLE001 - handed to on_failure or raised by map_tasks
        return None, error


def _result(future) -> tuple[Any, Exception | None]:
    """(the future's result, None), or (None, the exception: the call's or a dead worker's)."""
    try:
        return future.result(), None
    except Exception as error:  # noqa: BLE001 - handed to on_failure or raised by map_tasks
        return None, error


def _on_processes(function, tasks: list, jobs: int) -> Iterator[tuple]:
    """(task, result, error) as each finishes on `jobs` spawned processes."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = {pool.submit(function, task): task for task in tasks}
        for future in as_completed(futures):
            yield (futures[future], *_result(future))
    except BaseException:  # Ctrl-C, SIGTERM, a caller that stopped: stop the workers too
        _stop(list((getattr(pool, "_processes", None) or {}).values()))
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _stop(processes, grace_s: float = 2.0) -> None:
    """Terminate the worker processes; kill those still alive after `grace_s` (a worker inside
    `run_system` turns SIGTERM into an orderly end of its run, which can take a while)."""
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(grace_s)
        if process.is_alive():
            process.kill()
            process.join(grace_s)


def _on_dask(function, tasks: list, jobs: int, scheduler: str) -> Iterator[tuple]:
    """(task, result, error) as each finishes on the Dask cluster `scheduler` ("local": a
    LocalCluster of `jobs` workers, closed at the end)."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as error:
        raise ClusterError(f"--scheduler {scheduler}: Dask is not installed "
                           f"(pip install 'dask[distributed]'): {error}") from None
    cluster = None
    try:
        if scheduler == "local":
            cluster = LocalCluster(n_workers=max(jobs, 1), threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout=30)
    except (OSError, TimeoutError) as error:
        if cluster is not None:
            cluster.close()
        raise ClusterError(f"--scheduler {scheduler}: cannot reach the Dask scheduler: "
                           f"{error}") from None
    try:
        futures = client.map(function, tasks, pure=False)
        by_key = {future.key: task for future, task in zip(futures, tasks)}
        for future in as_completed(futures):
            yield (by_key[future.key], *_result(future))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


__all__ = ["map_tasks", "ClusterError"]
