"""Runs on the local pool of worker processes, Ctrl-C left to the parent (a sweep's chunks, a study's runs)."""

from __future__ import annotations

import itertools
import signal


class WorkerDied(RuntimeError):
    """A worker process died while running item ``index`` (a crash in compiled code, the out-of-memory killer)."""

    def __init__(self, index):
        super().__init__(f"a worker process died while running item {index}")
        self.index = index


def ignore_sigint():
    """Pool workers leave Ctrl-C to the parent, which stops them (:func:`run_local`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_local(fn, todo, make_args, n: int, finished) -> None:
    """``fn(make_args(i))`` for each ``i`` of ``todo`` on ``n`` worker processes, at most ``2 n`` queued at a time;
    ``finished(i, result)`` as each one ends (in the parent, in the order they end). Ctrl-C terminates the workers
    at once (what ``finished`` kept stays); a worker that dies raises :class:`WorkerDied`."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool
    todo = iter(todo)
    ex = ProcessPoolExecutor(n, initializer=ignore_sigint)
    running: dict = {}
    try:
        for i in itertools.islice(todo, 2 * n):
            running[ex.submit(fn, make_args(i))] = i
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                i = running.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    raise WorkerDied(i) from None
                finished(i, result)
                for j in itertools.islice(todo, 1):
                    running[ex.submit(fn, make_args(j))] = j
    except BaseException:
        for proc in list(getattr(ex, "_processes", {}).values()):   # stop the workers now, not after their item
            proc.terminate()
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown()


def run_dask(client, fn, todo, make_args, finished) -> None:
    """``fn(make_args(i))`` for each ``i`` of ``todo`` on a Dask cluster, at most two per worker thread queued at a
    time (a huge sweep never holds all its futures); ``finished(i, result)`` as each one ends. Ctrl-C, or an item
    that raised, cancels what is queued."""
    from dask.distributed import as_completed
    todo = iter(todo)
    window = 2 * max(1, sum(client.nthreads().values()))
    futures = {}
    for i in itertools.islice(todo, window):
        futures[client.submit(fn, make_args(i), pure=False)] = i
    queue = as_completed(list(futures))
    try:
        for fut in queue:
            finished(futures.pop(fut), fut.result())
            for j in itertools.islice(todo, 1):
                nxt = client.submit(fn, make_args(j), pure=False)
                futures[nxt] = j
                queue.add(nxt)
    except BaseException:                  # Ctrl-C or a failed item: nothing left running on the cluster
        client.cancel(list(futures))
        raise


def connect_dask(address: str, error=RuntimeError):
    """A Dask client of the scheduler at ``address``; ``error`` (one line) where Dask is missing or the scheduler
    cannot be reached."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise error('--cluster needs Dask: pip install "bilateral[cluster]"') from None
    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as err:
        raise error(f"cannot reach the Dask scheduler at {address}: "
                    f"{str(err).splitlines()[0] if str(err) else type(err).__name__}") from None
