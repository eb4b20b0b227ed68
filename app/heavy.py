"""CPU-heavy requests (refits, large planner batches) in worker processes, a bounded few at once.

The event loop and the thread pool serve participants; one refit (1–2 s of numpy, scikit-learn
and matplotlib) or one 14 MB planner batch (6 s of parsing, validation and features) run on
either would hold the interpreter lock and make every participant wait behind it. So they run
in a :class:`concurrent.futures.ProcessPoolExecutor` of ``Settings.heavy_workers`` processes
(spawned, not forked: the app process has threads), each with its own database engine.

Admission: at most ``heavy_workers + heavy_queue`` heavy requests are inside the app at once
(:meth:`HeavyPool.enter`, checked before their body is read, so waiting requests hold no
memory); the rest get 503 with ``Retry-After``. A request that waits longer than
``queue_timeout_s`` for a process gets the same.

Worker processes exit by themselves when the app process that started them disappears
(:func:`watch_parent`), so a killed server leaves nothing running. The processes of one
database belong to the process, not to one app instance: an app built again in the same process
(tests, scripts) reuses them, and they are stopped when the process exits.
"""

from __future__ import annotations

import asyncio
import atexit
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from sqlalchemy.orm import Session, sessionmaker

from analysis.errors import HeavyBusyError

__all__ = [
    "PLANNER_INLINE_BYTES",
    "HeavyBusyError",
    "HeavyPool",
    "watch_parent",
    "worker_sessionmaker",
]

log = logging.getLogger("tdbm.app")

T = TypeVar("T")

#: Planner bodies up to this size are answered in the app process (a scene with scores is
#: ~5 kB and takes ~4 ms); larger ones, or ones without a length, go to the heavy workers.
#: Defined here, where heavy work is decided, so that both the request middleware
#: (app.web.limits) and the planner route (app.api.planner) read it without app.api
#: importing app.web (which imports app.api: a cycle).
PLANNER_INLINE_BYTES = 64_000

#: How often a worker checks that its parent is alive [s].
PARENT_POLL_S = 0.5

_worker_sessions: sessionmaker[Session] | None = None

#: (database URL, processes) → the executor serving it in this process (module docstring).
_executors: dict[tuple[str, int], ProcessPoolExecutor] = {}
_executors_lock = threading.Lock()


def _shutdown_all() -> None:
    with _executors_lock:
        for executor in _executors.values():
            executor.shutdown(wait=True, cancel_futures=True)
        _executors.clear()


atexit.register(_shutdown_all)


def watch_parent(parent_pid: int) -> None:
    """Exit this process (SIGTERM to itself, so it shuts down cleanly) once ``parent_pid`` is no
    longer its parent: the parent died, even by ``kill -9``, and this process was re-parented.
    Runs a daemon thread; polling ``getppid`` is portable where ``PR_SET_PDEATHSIG`` is not."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="tdbm-parent-watch", daemon=True).start()


def _init_worker(database_url: str, parent_pid: int, pool_size: int) -> None:
    global _worker_sessions
    from app.db import make_engine, make_sessionmaker

    # The parent handles Ctrl-C; a worker interrupted mid-job would only print a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watch_parent(parent_pid)
    _worker_sessions = make_sessionmaker(make_engine(database_url, pool_size=pool_size))


def worker_sessionmaker() -> sessionmaker[Session]:
    """The database sessions of the current worker process (set up when it started)."""
    if _worker_sessions is None:
        raise RuntimeError("worker_sessionmaker() is only available inside a heavy worker")
    return _worker_sessions


def _ping() -> int:
    return os.getpid()


class HeavyPool:
    """A bounded pool of worker processes for heavy requests (module docstring).

    Parameters
    ----------
    database_url : str
        The workers open their own engine on it.
    workers : int
        Processes, and so heavy requests running at once.
    queue : int
        Heavy requests that may wait for a process; more get :class:`HeavyBusyError`.
    wait_s : float
        Longest wait for a process [s].
    run_s : float
        Longest run of one request's work [s]; past it the request gets
        :class:`HeavyBusyError` (a 503). The process cannot be stopped mid-job, so the job keeps
        its slot until it ends and the pool never runs more than ``workers`` jobs.
    """

    def __init__(
        self, database_url: str, *, workers: int, queue: int, wait_s: float, run_s: float
    ) -> None:
        self.database_url = database_url
        self.workers = workers
        self.capacity = workers + queue
        self.wait_s = wait_s
        self.run_s = run_s
        self.inside = 0
        self._running: asyncio.Semaphore | None = None

    def enter(self) -> bool:
        """Count a heavy request in (False: the pool and its queue are full: answer 503)."""
        if self.inside >= self.capacity:
            return False
        self.inside += 1
        return True

    def leave(self) -> None:
        self.inside -= 1

    def _pool(self) -> ProcessPoolExecutor:
        key = (self.database_url, self.workers)
        with _executors_lock:
            executor = _executors.get(key)
            if executor is None or getattr(executor, "_broken", False):
                executor = _executors[key] = ProcessPoolExecutor(
                    max_workers=self.workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_worker,
                    initargs=(self.database_url, os.getpid(), 2),
                )
            return executor

    def prewarm(self) -> list[Future[Any]]:
        """Start the worker processes now rather than on the first heavy request; the futures
        finish once each process is up (the server does not wait for them)."""
        pool = self._pool()
        return [pool.submit(_ping) for _ in range(self.workers)]

    async def run(self, fn: Callable[..., T], /, *args: Any) -> T:
        """``fn(*args)`` in a worker process; ``fn`` and its arguments must pickle."""
        if self._running is None:
            self._running = asyncio.Semaphore(self.workers)
        try:
            await asyncio.wait_for(self._running.acquire(), self.wait_s)
        except TimeoutError:
            raise HeavyBusyError(
                f"no worker for heavy requests became free within {self.wait_s:g} s"
            ) from None
        running = self._running
        try:
            job = self._pool().submit(fn, *args)
        except BrokenProcessPool:
            running.release()
            raise HeavyBusyError("a worker for heavy requests stopped; please retry") from None
        # The slot is freed when the job ends, not when the request stops waiting for it.
        loop = asyncio.get_running_loop()
        job.add_done_callback(lambda _: loop.call_soon_threadsafe(running.release))
        try:
            return await asyncio.wait_for(asyncio.wrap_future(job), self.run_s)
        except TimeoutError:
            raise HeavyBusyError(
                f"the heavy request ran longer than {self.run_s:g} s; please retry later"
            ) from None
        except BrokenProcessPool:
            # A worker died (killed, out of memory): the next request gets a fresh pool.
            raise HeavyBusyError("a worker for heavy requests stopped; please retry") from None
