"""cosim/parallel.py: one function over many tasks, here, on local processes or on Dask."""

import math
import os
import sys

import pytest

from biped_cosim.cosim.parallel import ClusterError, map_tasks


def failed(task, error):
    return ("failed", task, type(error).__name__)


@pytest.mark.parametrize("jobs", [1, 2])
def test_every_task_gives_its_result_or_its_failure_here_and_on_processes(jobs):
    results = list(map_tasks(math.sqrt, [4.0, -1.0, 9.0], jobs, on_failure=failed))
    assert sorted(results, key=str) == sorted([2.0, ("failed", -1.0, "ValueError"), 3.0], key=str)
    with pytest.raises(ValueError, match="math domain error"):   # no on_failure: raised
        list(map_tasks(math.sqrt, [4.0, -1.0], jobs))


def test_a_dead_worker_is_a_failure_of_its_task():
    assert list(map_tasks(os._exit, [3], 2, on_failure=failed)) == [
        ("failed", 3, "BrokenProcessPool")]


def test_a_missing_dask_is_named_before_any_task_runs(monkeypatch, tmp_path):
    from biped_cosim.analysis.poincare import AnalysisError, _map_walks
    from biped_cosim.app import campaign

    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    message = r"--scheduler local: Dask is not installed \(pip install 'dask\[distributed\]'\)"
    with pytest.raises(ClusterError, match=message) as raised:
        next(map_tasks(math.sqrt, [4.0], 2, "local"))
    assert isinstance(raised.value, RuntimeError)
    with pytest.raises(AnalysisError, match=message):
        next(_map_walks([None], 2, "local"))
    monkeypatch.setattr(campaign, "run_scenario", lambda task: pytest.fail("a run started"))
    with pytest.raises(RuntimeError, match=message):
        campaign.run_campaign(tmp_path, ("random",), count=1, scheduler="local")


def test_the_same_results_on_a_local_dask_cluster():
    pytest.importorskip("dask.distributed")
    results = list(map_tasks(math.sqrt, [4.0, -1.0, 9.0], 1, "local", on_failure=failed))
    assert sorted(results, key=str) == sorted([2.0, ("failed", -1.0, "ValueError"), 3.0], key=str)


def stubborn(seconds):
    """Return at once for 0, else ignore SIGTERM (as a worker inside run_system turns it into an
    orderly end of its run) and sleep."""
    import signal
    import time
    if seconds:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        time.sleep(seconds)
    return seconds


def test_a_caller_that_stops_stops_workers_that_ignore_sigterm():
    import multiprocessing
    import time
    outcomes = map_tasks(stubborn, [0, 60, 60], 2)
    assert next(outcomes) == 0
    started = time.perf_counter()
    outcomes.close()
    assert time.perf_counter() - started < 20.0
    deadline = time.perf_counter() + 10.0
    while multiprocessing.active_children() and time.perf_counter() < deadline:
        time.sleep(0.1)
    assert not [p for p in multiprocessing.active_children() if "Process" in type(p).__name__
                and p.is_alive()]
