"""Engines that execute sweep runs: a local process pool, or a dask.distributed cluster.

An engine is a function ``engine(runs, on_result, *, workers, scheduler)`` that calls
``on_result(row)`` in the calling process for every finished run, in completion order. Only
the caller touches the results store; workers compute and send rows back. Both engines keep
a bounded window of runs in flight (a few per worker) rather than submitting thousands at
once: memory stays flat, and Ctrl-C has little to cancel.

On KeyboardInterrupt an engine stops submitting, hands over every run that has already
finished, stops its workers and re-raises.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import os
import signal
import socket
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from ..errors import AttnplanError, InputError
from .sweep import RunSpec, execute_run

logger = logging.getLogger(__name__)

OnResult = Callable[[dict[str, Any]], None]
# Runs in flight per worker: enough that no worker idles while the main process stores.
IN_FLIGHT_PER_WORKER = 2


class EngineError(AttnplanError):
    """The engine itself failed (a worker process died, the scheduler went away): exit 1."""


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def _ignore_stop_signals() -> None:
    # Ctrl-C (and a batch system's SIGTERM) reach the whole process group; only the main
    # process decides what to do: store what has finished, then end the workers (SIGKILL).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def run_local(runs: Sequence[RunSpec], on_result: OnResult, *, workers: int | None = None, scheduler: str | None = None) -> None:
    """A :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes (default: one per core)."""
    if scheduler is not None:
        raise InputError("--scheduler applies to --engine dask only")
    workers = workers or default_workers()
    # forkserver, not fork: the parent may hold threads (a dask client, a progress thread),
    # and forking those is unsafe. Preloading the solvers makes each worker start in
    # milliseconds instead of importing numba and OR-Tools again.
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["attnplan.experiments.sweep"])
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_ignore_stop_signals)
    pending: set[Future] = set()
    queue = iter(runs)
    try:
        def submit() -> None:
            for spec in queue:
                pending.add(pool.submit(execute_run, spec))
                if len(pending) >= workers * IN_FLIGHT_PER_WORKER:
                    return

        submit()
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                pending.discard(future)
                on_result(_row(future))
            submit()
    except KeyboardInterrupt:
        for future in list(pending):
            if future.done() and not future.cancelled() and future.exception() is None:
                on_result(future.result())
        _stop(pool)
        raise
    except BrokenProcessPool:
        _stop(pool)
        raise EngineError("a worker process died (out of memory? killed?); finished runs are stored, re-run to resume") from None
    pool.shutdown(wait=True)


def _row(future: Future) -> dict[str, Any]:
    try:
        return future.result()
    except BrokenProcessPool:
        raise
    except Exception as exc:  # execute_run catches everything; this is pickling or the pool
        raise EngineError(f"a run could not be executed: {type(exc).__name__}: {exc}") from None


def _stop(pool: ProcessPoolExecutor) -> None:
    # Python < 3.14 has no terminate_workers(); a run in progress may take its whole time
    # limit, so end the worker processes (ours) instead of waiting for them. Taken before
    # shutdown(), which forgets them.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.kill()
    for process in processes:
        process.join(timeout=5)


def run_dask(runs: Sequence[RunSpec], on_result: OnResult, *, workers: int | None = None, scheduler: str | None = None) -> None:
    """dask.distributed: a LocalCluster of ``workers`` single-threaded processes, or the
    running cluster at ``scheduler`` (``tcp://host:8786``), whose workers need attnplan installed."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError("--engine dask needs dask.distributed: pip install 'dask[distributed]'") from None
    if scheduler is not None and workers is not None:
        raise InputError("--workers sets the size of a local dask cluster; with --scheduler the cluster's workers run the sweep")
    cluster = None
    try:
        if scheduler is None:
            cluster = LocalCluster(
                n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
                # No dashboard, and its HTTP server on a free port: other clusters may run here.
                dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"}, silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        else:
            _probe(scheduler)
            client = Client(scheduler, timeout="20s")
    except OSError as exc:
        if cluster is not None:
            cluster.close()
        raise EngineError(f"cannot reach the dask scheduler {scheduler or '(local)'}: {exc}") from None
    try:
        _run_on_client(client, runs, on_result, as_completed)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _probe(address: str) -> None:
    """Fail in a moment, not after the client's 20 s of retries, when nothing listens there."""
    scheme, _, rest = address.rpartition("://")
    if scheme not in ("", "tcp"):
        return  # tls, ucx, inproc: let dask connect
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--scheduler {address}: expected tcp://HOST:PORT")
    with socket.create_connection((host.strip("[]"), int(port)), timeout=10):
        pass


def _run_on_client(client: Any, runs: Sequence[RunSpec], on_result: OnResult, as_completed: Any) -> None:
    threads = sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()) or 1
    window = max(4, threads * IN_FLIGHT_PER_WORKER)
    queue = iter(runs)
    # The run key names the task, so a cluster shared by two drivers computes a run once.
    first = [client.submit(execute_run, spec, key=f"attnplan-run-{spec.key}", pure=False) for spec in itertools.islice(queue, window)]
    stream = as_completed(first)
    pending = set(first)
    try:
        for future in stream:
            pending.discard(future)
            if future.status != "finished":
                raise EngineError(f"a run failed on the cluster: {future.exception()!r}; finished runs are stored, re-run to resume")
            on_result(future.result())
            future.release()
            spec = next(queue, None)
            if spec is not None:
                new = client.submit(execute_run, spec, key=f"attnplan-run-{spec.key}", pure=False)
                pending.add(new)
                stream.add(new)
    except KeyboardInterrupt:
        for future in list(pending):
            if future.status == "finished":
                on_result(future.result())
        client.cancel(list(pending))
        raise


ENGINES: dict[str, Callable[..., None]] = {"local": run_local, "dask": run_dask}
