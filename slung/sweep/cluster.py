"""Dask sessions of the CLI: a local cluster or an existing scheduler, tasks, clean interrupts.

:func:`dask_client` yields a ``distributed.Client``: by default on a
``LocalCluster`` of one single-threaded worker *process* per core (started and closed here;
the scheduler lives in this process, nothing to install or start), or on the scheduler at
``tcp://HOST:PORT``. :func:`run_tasks` submits the tasks, reports progress as they finish
and, on any exception (Ctrl-C included), cancels every pending future before re-raising;
leaving :func:`dask_client` then closes the client and the local cluster.

Dask itself is imported inside the functions: ``slung --help`` stays light.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import threading
from typing import Any, Callable, Iterator, Sequence

from dynamics.errors import InvalidInputError

__all__ = ["dask_client", "run_tasks", "cpu_count", "check_scheduler_address",
           "cluster_cores"]

_ADDRESS = re.compile(r"^(tcp|tls|ucx|inproc)://[^\s:/]+(:\d{1,5})?$")

#: Seconds to connect to a scheduler, and to wait for its workers.
CONNECT_TIMEOUT = 30.0
WORKER_TIMEOUT = 60.0


def cpu_count() -> int:
    """Cores available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def check_scheduler_address(address: str) -> str:
    """``address`` if it looks like ``tcp://HOST:PORT``; else :class:`InvalidInputError`."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise InvalidInputError(f"--scheduler must be an address like tcp://HOST:PORT, got "
                                f"{address!r}")
    return address.strip()


#: Above CRITICAL: the scheduler of a local cluster lives in this process, and its log lines
#: (e.g. "Closed comm ... while trying to write" when a Ctrl-C closes the client first) are
#: not the CLI's one-line messages; real failures reach the CLI as exceptions.
_SILENT = logging.CRITICAL + 1


def _quiet_dask_logs() -> None:
    for name in ("distributed", "distributed.worker", "distributed.nanny",
                 "distributed.scheduler", "distributed.core", "distributed.comm",
                 "distributed.client", "distributed.batched", "distributed.deploy",
                 "tornado", "asyncio"):
        logging.getLogger(name).setLevel(_SILENT)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while the local worker processes are spawned.

    An ignored signal stays ignored across fork + exec (and Python keeps it so), so the
    workers never see a terminal Ctrl-C, which goes to the whole foreground process group:
    only this process gets it, cancels the tasks and closes the cluster, instead of every
    worker dying with a traceback. (Blocking the signal instead would not reach the workers:
    dask spawns them from its event-loop thread.) A Ctrl-C during the start is lost.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client``, closed (with its local cluster) on exit, whatever happens.

    Parameters
    ----------
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a running scheduler; default: a new local cluster.
    workers : int, optional
        Local cluster: the number of worker processes (default :func:`cpu_count`), each with
        one thread. Existing scheduler: wait until at least this many workers are connected
        (default 1).
    """
    from dask.distributed import Client, LocalCluster

    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise InvalidInputError(f"--workers must be >= 1, got {workers!r}")
    _quiet_dask_logs()
    cluster = client = None
    try:
        if scheduler is None:
            with _sigint_ignored():
                cluster = LocalCluster(n_workers=int(workers or cpu_count()),
                                       threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=_SILENT)
            client = Client(cluster)
        else:
            address = check_scheduler_address(scheduler)
            try:
                client = Client(address, timeout=CONNECT_TIMEOUT)
            except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, comm errors
                raise InvalidInputError(f"cannot connect to the Dask scheduler at {address}: "
                                        f"{' '.join(str(exc).split()) or type(exc).__name__}"
                                        ) from None
            need = int(workers or 1)
            try:
                client.wait_for_workers(need, timeout=WORKER_TIMEOUT)
            except Exception:  # noqa: BLE001 - TimeoutError (type differs between versions)
                have = len(client.scheduler_info().get("workers", {}))
                raise InvalidInputError(f"the Dask scheduler at {address} has {have} worker(s) "
                                        f"after {WORKER_TIMEOUT:g} s; needed {need}") from None
        yield client
    finally:
        if client is not None:
            with contextlib.suppress(Exception):
                client.close(timeout=10)
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=10)


def cluster_cores(client: Any) -> tuple[int, int]:
    """(workers, cores = worker threads) of the client's cluster."""
    nthreads = client.nthreads()
    return len(nthreads), int(sum(nthreads.values()))


def run_tasks(client: Any, func: Callable, batches: Sequence[Any], *args: Any,
              sizes: Sequence[int] | None = None,
              progress: Callable[[int, int], None] | None = None,
              on_result: Callable[[int, Any], None] | None = None,
              name: str = "slung") -> list[Any]:
    """``func(*args, batch)`` for every batch on the cluster; the results in batch order.

    As tasks finish, ``on_result(i, result)`` is called for batch ``i``, then
    ``progress(done, total)``, counted in ``sizes`` (items per batch; default 1 each).
    On an exception -- a task's, or ``KeyboardInterrupt`` -- every
    unfinished future is cancelled before it propagates.
    """
    from dask.base import tokenize
    from dask.distributed import as_completed

    sizes = list(sizes) if sizes is not None else [1] * len(batches)
    total = int(sum(sizes))
    token = tokenize(func.__name__, len(batches), os.getpid(), id(batches))
    futures = [client.submit(func, *args, b, key=f"{name}-{i:06d}-{token}", pure=False)
               for i, b in enumerate(batches)]
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[Any] = [None] * len(futures)
    done = 0
    try:
        for fut in as_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()        # re-raises a task's exception here
            if on_result is not None:
                on_result(i, results[i])
            done += sizes[i]
            if progress is not None:
                progress(done, total)
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(futures, force=True)
        raise
    finally:
        for fut in futures:
            with contextlib.suppress(Exception):
                fut.release()
    return results
