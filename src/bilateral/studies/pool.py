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
