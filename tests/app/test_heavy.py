"""The heavy-work pool's run limit, with a real worker process: a job past ``run_s`` answers
the request with HeavyBusyError, keeps its slot until it ends, and the pool then runs the next."""

from __future__ import annotations

import asyncio
import operator
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from analysis.errors import HeavyBusyError
from app.db import upgrade
from app.heavy import HeavyPool


def test_a_job_over_the_run_limit_is_a_busy_error_and_keeps_its_slot(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'heavy.db'}"
    upgrade(url)  # the workers open an engine on it
    pool = HeavyPool(url, workers=1, queue=1, wait_s=30.0, run_s=1.0)
    # the process is up before the 1 s limit applies: spawning it (imports and all) may take
    # longer than that on a loaded machine
    for started in pool.prewarm():
        started.result(timeout=120)

    async def scenario() -> tuple[int, float, float]:
        assert await pool.run(operator.add, 2, 3) == 5  # the process is warm
        t0 = time.monotonic()
        with pytest.raises(HeavyBusyError, match="longer than 1 s"):
            await pool.run(time.sleep, 3.0)
        timed_out = time.monotonic() - t0
        # the sleeping job still holds the only slot: the next request waits for it to end
        result = await pool.run(operator.mul, 6, 7)
        return result, timed_out, time.monotonic() - t0

    # A loop of its own in a thread of its own: other tests (Playwright's sync API) may leave
    # an event loop running in this thread, where asyncio.run refuses to start.
    with ThreadPoolExecutor(1) as thread:
        result, timed_out, total = thread.submit(lambda: asyncio.run(scenario())).result()
    assert result == 42
    assert 1.0 <= timed_out < 2.5
    assert total >= 3.0
