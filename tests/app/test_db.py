"""app.db's SQLite writer queue: first come first served, and never left held."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from sqlalchemy import text
from sqlalchemy.orm import Session

from app.db import _FifoLock, begin_write, make_engine


def test_fifo_lock_hands_over_in_arrival_order() -> None:
    lock = _FifoLock()
    assert lock.acquire(timeout=1)
    order: list[int] = []
    threads = []
    for i in range(8):
        t = threading.Thread(target=lambda i=i: (lock.acquire(timeout=10), order.append(i)))
        t.start()
        threads.append(t)
        time.sleep(0.02)  # arrive one after the other
    for _ in range(8):
        lock.release()
        time.sleep(0.02)
    for t in threads:
        t.join(5)
    assert order == list(range(8))
    lock.release()
    assert lock.acquire(timeout=0.1)  # free again once every waiter had its turn


def test_fifo_lock_wait_runs_out() -> None:
    lock = _FifoLock()
    assert lock.acquire(timeout=1)
    t0 = time.monotonic()
    assert lock.acquire(timeout=0.2) is False
    assert 0.15 < time.monotonic() - t0 < 2
    lock.release()
    assert lock.acquire(timeout=0.1)  # the timed-out waiter left no claim behind


def test_sqlite_write_turn_is_released_by_commit_rollback_and_errors(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'w.db'}")
    try:
        with engine.begin() as conn:
            conn.execute(text("CREATE TABLE t (x INTEGER PRIMARY KEY)"))
        with Session(engine) as session:
            begin_write(session)
            session.execute(text("INSERT INTO t VALUES (1)"))
            session.commit()
            begin_write(session)
            session.execute(text("INSERT INTO t VALUES (2)"))
            session.rollback()
            begin_write(session)
            try:
                session.execute(text("INSERT INTO t VALUES (1)"))  # duplicate key
            except Exception:
                session.rollback()
        # Every turn came back: a writer on another connection gets one at once.
        with Session(engine) as other:
            t0 = time.monotonic()
            begin_write(other)
            other.execute(text("INSERT INTO t VALUES (3)"))
            other.commit()
            assert time.monotonic() - t0 < 1
            assert other.execute(text("SELECT count(*) FROM t")).scalar() == 2
    finally:
        engine.dispose()
