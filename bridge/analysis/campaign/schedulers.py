"""Where the runs execute: in this process, a local process pool, or a Dask cluster.

Every scheduler maps the same pure function (:func:`.run.fly_task`) over plan entries and
yields rows as they finish, in completion order; the caller streams them to disk. The
scheduler is a parameter of the campaign, never part of a run.

- ``local`` with one worker: the runs execute in this process, one after another.
- ``local`` with N workers: a :class:`concurrent.futures.ProcessPoolExecutor` (fork where
  the platform has it, so workers start without re-importing); workers ignore SIGINT, so
  Ctrl-C reaches only the parent, which stops submitting and keeps what finished.
- ``dask``: a :class:`dask.distributed.LocalCluster` of N single-threaded worker processes.
- ``tcp://host:port`` (any other address): an existing Dask scheduler.
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from quadpayload.bridge.analysis.campaign.space import CampaignError

log = logging.getLogger(__name__)

Task = tuple[int, int, dict[str, float]]


def default_workers() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def describe(scheduler: str) -> str:
    """``local``, ``dask`` or ``dask@ADDRESS`` for summaries."""
    return scheduler if scheduler in ("local", "dask") else f"dask@{scheduler}"


def check_scheduler(scheduler: str, workers: int) -> None:
    """Refuse a bad scheduler or worker count before anything is written."""
    if workers < 1:
        raise CampaignError(f"--workers must be at least 1, got {workers}")
    if scheduler == "local":
        return
    if scheduler != "dask" and "://" not in scheduler:
        raise CampaignError(
            f"--scheduler {scheduler!r}: use local, dask, or a Dask scheduler address such as "
            "tcp://host:8786"
        )
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise CampaignError(
            "--scheduler dask needs dask.distributed: pip install 'quadpayload[cluster]'"
        ) from None


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_tasks(
    fn: Callable[[Any, Task], dict[str, Any]],
    setup: Any,
    tasks: Iterable[Task],
    scheduler: str = "local",
    workers: int = 1,
) -> Iterator[dict[str, Any]]:
    """Yield ``fn(setup, task)`` for every task, in completion order.

    Closing the generator (or an exception in the consumer, e.g. KeyboardInterrupt) cancels
    what has not started; runs in progress finish in their workers and are dropped.
    """
    tasks = list(tasks)
    if not tasks:
        return
    if scheduler == "local":
        if workers == 1:
            for task in tasks:
                yield fn(setup, task)
            return
        yield from _run_pool(fn, setup, tasks, workers)
        return
    yield from _run_dask(fn, setup, tasks, scheduler, workers)


def _run_pool(fn, setup, tasks: list[Task], workers: int) -> Iterator[dict[str, Any]]:
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_ignore_sigint
    )
    # A bounded window of submitted runs: an interrupt cancels little, and memory stays flat.
    window = 4 * workers
    pending: set[concurrent.futures.Future] = set()
    it = iter(tasks)
    try:
        for task in it:
            pending.add(pool.submit(fn, setup, task))
            if len(pending) >= window:
                break
        while pending:
            done, pending = concurrent.futures.wait(
                pending, return_when=concurrent.futures.FIRST_COMPLETED
            )
            for fut in done:
                for task in it:
                    pending.add(pool.submit(fn, setup, task))
                    break
                yield fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_dask(fn, setup, tasks: list[Task], scheduler: str, workers: int):
    from distributed import Client, LocalCluster, as_completed

    # distributed logs every cluster event at INFO on its own handlers; keep the CLI quiet.
    logging.getLogger("distributed").setLevel(max(logging.WARNING, log.getEffectiveLevel()))
    cluster = None
    if scheduler == "dask":
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.WARNING,
        )
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=10)
        except OSError as exc:
            raise CampaignError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    try:
        remote_setup = client.scatter(setup, broadcast=True)
        futures = [client.submit(fn, remote_setup, task, pure=False) for task in tasks]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.cancel(futures)
    finally:
        # A loaded machine makes the nanny warn that it had to kill a worker that was slow
        # to exit after the last run: nothing was lost by then, so it is not worth a line.
        logging.getLogger("distributed").setLevel(logging.ERROR)
        client.close()
        if cluster is not None:
            cluster.close()
