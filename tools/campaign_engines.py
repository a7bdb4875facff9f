"""Where a campaign's runs execute: local worker processes, or a Dask cluster.

Both engines take the runs still to do and hand each finished result to ``record`` in the
calling process, as it arrives — the caller is the only writer of the campaign's results,
so a run counts once it is recorded, and a run that was in flight when the campaign
stopped is simply done again on resume. On Ctrl-C (or SIGTERM, which ``ams-campaign``
turns into the same interrupt) the workers are stopped before the interrupt propagates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from tools.inproc import run_inproc
from tools.pool import WorkerDiedError, run_in_workers
from tools.run_spec import RunSpec

__all__ = ["ENGINES", "RunTask", "fly", "run_dask", "run_local"]

ENGINES = ("local", "dask")
_CONNECT_TIMEOUT_S = 30.0  # to reach a Dask scheduler (a LocalCluster is local: immediate)


@dataclass(frozen=True)
class RunTask:
    index: int
    spec: RunSpec
    sample: dict  # the sampled inputs, as recorded with the result


def fly(task: RunTask) -> dict:
    """One run, in a worker. A run that fails (diverges, leaves the scoring window empty)
    is a result of the campaign like any other: recorded with its error, not retried."""
    record = {"index": task.index, "sample": task.sample}
    try:
        metrics, _ = run_inproc(task.spec)
    except (RuntimeError, ValueError, FloatingPointError) as err:
        return {**record, "error": f"{type(err).__name__}: {err}"}
    return {**record, "metrics": metrics}


def run_local(tasks: Sequence[RunTask], workers: int, record: Callable[[dict], None]) -> None:
    """``workers`` local processes (:func:`tools.pool.run_in_workers`), one run per task,
    results in the order they finish. A worker that dies (killed, out of memory) stops the
    campaign with RuntimeError rather than leaving its run waited for: what was recorded
    stays, and resuming flies the rest. On an interrupt the runs in flight are not
    recorded: resume does them again."""
    try:
        run_in_workers(fly, tasks, workers, record)
    except WorkerDiedError as err:
        raise RuntimeError(
            f"{err}; the runs recorded are kept: the same command continues the campaign"
        ) from None


def run_dask(
    tasks: Sequence[RunTask],
    workers: int,
    record: Callable[[dict], None],
    scheduler: str | None = None,
) -> None:
    """On the Dask cluster at ``scheduler`` (its workers need this project installed), or
    on a LocalCluster of ``workers`` single-threaded processes when no address is given."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as err:
        raise RuntimeError(f"--engine dask needs dask.distributed ({err})") from None
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        )
    try:
        try:
            client = Client(scheduler or cluster, timeout=_CONNECT_TIMEOUT_S)
        except OSError as err:  # no scheduler at that address, or it did not answer in time
            raise RuntimeError(f"--scheduler {scheduler}: {err}") from None
        with client:
            # pure=False: two runs with equal inputs are still two runs of the campaign
            futures = client.map(fly, list(tasks), pure=False)
            try:
                for future in as_completed(futures):
                    record(future.result())
            except BaseException:
                client.cancel(futures)
                raise
    finally:
        if cluster is not None:
            cluster.close()
