"""Engines that execute sweep runs: a local process pool, or a dask.distributed cluster.

An engine is a function ``engine(work, runs, on_result, *, workers, scheduler)`` that
computes ``work(run)`` for every run (a picklable module-level function; each run has a
``key``) and calls ``on_result(row)`` in the calling process for every finished one, in
completion order. Engines know nothing of sweeps: the work function comes from the caller
(``sweep.run_sweep`` passes ``sweep.execute_run``). Only the caller touches the results
store; workers compute and send rows back. Both engines keep
a bounded window of runs in flight (a few per worker) rather than submitting thousands at
once: memory stays flat, and Ctrl-C has little to cancel.

On KeyboardInterrupt an engine stops submitting, hands over every run that has already
finished, stops its workers and re-raises. Local workers also end when the driver dies
without a word (``kill -9``): each watches a pipe whose write end only the driver holds.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import itertools
import logging
import multiprocessing
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from ..errors import EngineError, InputError

logger = logging.getLogger(__name__)

OnResult = Callable[[dict[str, Any]], None]
Work = Callable[[Any], dict[str, Any]]
# Runs in flight per worker: enough that no worker idles while the main process stores.
IN_FLIGHT_PER_WORKER = 2
# Seconds a dask scheduler has to answer the handshake; a port where something else listens
# (and says nothing) would otherwise hold the client forever.
HANDSHAKE_TIMEOUT = 10.0
# The loggers of distributed that print tracebacks when a remote scheduler goes away; we
# report that in one line instead.
_NOISY_LOGGERS = ("distributed.client", "distributed.comm", "distributed.core", "distributed.batched", "distributed.utils")


class SchedulerLost(EngineError):
    """The dask scheduler went away mid-sweep; what finished is stored."""

    def __init__(self, address: str, *, stored: int | None = None, total: int | None = None) -> None:
        self.address, self.stored, self.total = address, stored, total
        count = "the finished runs are stored" if stored is None else f"{stored} of {total} runs are stored"
        super().__init__(f"lost the dask scheduler at {address}; {count}; run the same command again to resume")


def preflight(engine: str, *, workers: int | None = None, scheduler: str | None = None) -> None:
    """Check the engine options, and that ``scheduler`` is a dask scheduler that answers,
    before anything is written: an error here leaves no results database behind."""
    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    if engine == "local":
        if scheduler is not None:
            raise InputError("a scheduler address applies to the dask engine only (the local engine starts its own processes)")
        return
    _import_distributed()
    if scheduler is not None:
        if workers is not None:
            raise InputError("a number of worker processes sets the size of a local dask cluster; with a scheduler address the cluster's own workers run the sweep")
        probe_scheduler(scheduler)


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise InputError("the dask engine needs dask.distributed: pip install 'dask[distributed]'") from None
    return distributed


def scheduler_host_port(address: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` (or ``HOST:PORT``) split; any other scheme is refused."""
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "", address
    if scheme not in ("", "tcp"):
        raise InputError(f"dask scheduler {address}: only tcp://HOST:PORT addresses are supported, not {scheme}://")
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit() or not 0 < int(port) < 65536 or any(c.isspace() or c in "/?#@" for c in host):
        raise InputError(f"dask scheduler {address}: expected tcp://HOST:PORT")
    return host, int(port)


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def _worker_start(driver_alive: Any) -> None:
    """A local worker's initializer: leave stop signals to the driver, and die with it."""
    # Ctrl-C (and a batch system's SIGTERM) reach the whole process group; only the main
    # process decides what to do: store what has finished, then end the workers (SIGKILL).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # A driver killed with -9 says nothing, and a worker in a run would compute (holding
    # hundreds of MB) for ever. The driver alone holds the write end of this pipe: when it
    # dies, the read end sees EOF, whatever the worker is doing.
    threading.Thread(target=_exit_when_closed, args=(driver_alive,), name="attnplan-driver-watch", daemon=True).start()
    # Belt and braces for a run in compiled code that holds the GIL: our parent is the
    # forkserver, which exits as soon as the driver does, and Linux then kills us.
    _die_with_parent()


def _exit_when_closed(connection: Any) -> None:
    try:
        while True:
            connection.recv_bytes()  # the driver never writes: this returns only at EOF
    except (EOFError, OSError):
        pass
    os._exit(1)


def _die_with_parent() -> None:
    """prctl(PR_SET_PDEATHSIG, SIGKILL) on Linux; nothing elsewhere."""
    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the call took effect
        os._exit(1)


def run_local(work: Work, runs: Sequence[Any], on_result: OnResult, *, workers: int | None = None, scheduler: str | None = None) -> None:
    """A :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes (default: one per core)."""
    if scheduler is not None:
        raise InputError("a scheduler address applies to the dask engine only (the local engine starts its own processes)")
    workers = workers or default_workers()
    # forkserver, not fork: the parent may hold threads (a dask client, a progress thread),
    # and forking those is unsafe. Preloading the work's module (the solvers) makes each
    # worker start in milliseconds instead of importing numba and OR-Tools again.
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([work.__module__])
    # Workers get only the read end (passed to them explicitly); the write end never leaves
    # this process, so it closes exactly when the driver ends, however it ends.
    watch, alive = context.Pipe(duplex=False)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_start, initargs=(watch,))
    pending: set[Future] = set()
    queue = iter(runs)
    try:
        def submit() -> None:
            for spec in queue:
                pending.add(pool.submit(work, spec))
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
    finally:
        watch.close()
    pool.shutdown(wait=True)
    alive.close()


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


def run_dask(work: Work, runs: Sequence[Any], on_result: OnResult, *, workers: int | None = None, scheduler: str | None = None) -> None:
    """dask.distributed: a LocalCluster of ``workers`` single-threaded processes, or the
    running cluster at ``scheduler`` (``tcp://host:8786``), whose workers need attnplan installed."""
    distributed = _import_distributed()
    if scheduler is not None and workers is not None:
        raise InputError("a number of worker processes sets the size of a local dask cluster; with a scheduler address the cluster's own workers run the sweep")
    cluster = None
    try:
        if scheduler is None:
            cluster = distributed.LocalCluster(
                n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
                # No dashboard, and its HTTP server on a free port: other clusters may run here.
                dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"}, silence_logs=logging.ERROR,
            )
            client = distributed.Client(cluster)
            address = cluster.scheduler_address
        else:
            probe_scheduler(scheduler)  # a deadline on the handshake, which Client has not
            address = scheduler
            try:
                client = distributed.Client(scheduler, timeout="20s")
            except (ValueError, TypeError) as exc:
                raise InputError(f"dask scheduler {scheduler}: {_first_line(exc)}") from None
    except OSError as exc:
        if cluster is not None:
            cluster.close()
        raise EngineError(f"cannot reach the dask scheduler {scheduler or '(local)'}: {_first_line(exc)}") from None
    try:
        with _quiet_distributed():
            _run_on_client(client, work, runs, on_result, distributed.as_completed, address=address)
    finally:
        with _quiet_distributed(), contextlib.suppress(Exception):
            client.close(timeout=5)
        if cluster is not None:
            cluster.close()


def probe_scheduler(address: str, timeout: float | None = None) -> None:
    """Fail in a moment with one line, not after the client's 20 s of retries (nothing listens)
    nor never (something that is not a dask scheduler listens and says nothing)."""
    host, port = scheduler_host_port(address)
    timeout = HANDSHAKE_TIMEOUT if timeout is None else timeout
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        raise EngineError(f"cannot reach the dask scheduler {address}: {_first_line(exc)}") from None
    from distributed.comm import connect

    async def identity() -> Any:
        comm = await connect(f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}", timeout=timeout)
        try:
            await comm.write({"op": "identity"})
            return await comm.read()
        finally:
            with contextlib.suppress(Exception):
                await comm.close()

    async def bounded() -> Any:
        return await asyncio.wait_for(identity(), timeout)

    try:
        with _quiet_distributed():
            reply = asyncio.run(bounded())
    except (TimeoutError, asyncio.TimeoutError):
        raise EngineError(f"{address}: is not a dask scheduler (no handshake within {timeout:g} s)") from None
    except Exception as exc:  # noqa: BLE001 - closed, garbage, refused: all mean "not a scheduler"
        raise EngineError(f"{address}: is not a dask scheduler (handshake failed: {type(exc).__name__}: {_first_line(exc)})") from None
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        kind = reply.get("type") if isinstance(reply, dict) else type(reply).__name__
        raise EngineError(f"{address}: is not a dask scheduler (it answered as {kind})")


@contextlib.contextmanager
def _quiet_distributed() -> Iterator[None]:
    loggers = [logging.getLogger(name) for name in _NOISY_LOGGERS]
    levels = [log.level for log in loggers]
    for log in loggers:
        log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for log, level in zip(loggers, levels, strict=True):
            log.setLevel(level)


def _first_line(exc: BaseException | None) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _lost_errors() -> tuple[type[BaseException], ...]:
    """The exceptions distributed raises for a future whose scheduler went away."""
    from concurrent.futures import CancelledError

    errors: list[type[BaseException]] = [asyncio.CancelledError, CancelledError, OSError]
    with contextlib.suppress(ImportError):
        from distributed.comm.core import CommClosedError

        errors.append(CommClosedError)
    with contextlib.suppress(ImportError):
        from distributed.client import FutureCancelledError

        errors.append(FutureCancelledError)
    return tuple(errors)


def _run_on_client(client: Any, work: Work, runs: Sequence[Any], on_result: OnResult, as_completed: Any, *, address: str = "") -> None:
    address = address or getattr(client, "scheduler_address", None) or "(unknown)"
    lost = _lost_errors()

    def gone() -> bool:
        return getattr(client, "status", "running") in ("closing", "closed", "connecting")

    try:
        threads = sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()) or 1
    except lost:
        raise SchedulerLost(address) from None
    window = max(4, threads * IN_FLIGHT_PER_WORKER)
    queue = iter(runs)
    pending: set[Any] = set()
    try:
        # The run key names the task, so a cluster shared by two drivers computes a run once.
        first = [client.submit(work, spec, key=f"attnplan-run-{spec.key}", pure=False) for spec in itertools.islice(queue, window)]
        stream = as_completed(first)
        pending.update(first)
        for future in stream:
            pending.discard(future)
            if future.status != "finished" and (future.status == "cancelled" or gone()):
                raise SchedulerLost(address)
            if future.status != "finished":
                raise EngineError(f"a run failed on the cluster: {_first_line(future.exception())}; finished runs are stored, re-run to resume")
            on_result(future.result())
            future.release()
            spec = next(queue, None)
            if spec is not None:
                new = client.submit(work, spec, key=f"attnplan-run-{spec.key}", pure=False)
                pending.add(new)
                stream.add(new)
    except KeyboardInterrupt:
        for future in list(pending):
            if future.status == "finished":
                with contextlib.suppress(*lost):
                    on_result(future.result())
        with contextlib.suppress(Exception):
            client.cancel(list(pending))
        raise
    except lost:
        raise SchedulerLost(address) from None


ENGINES: dict[str, Callable[..., None]] = {"local": run_local, "dask": run_dask}
