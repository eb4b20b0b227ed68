"""The WebKit driver keeper (tests/helpers/browsers.py): a WebKitWebDriver that stops
answering is replaced, so one engine hang costs one test, not every WebKit test after it."""

from __future__ import annotations

import os
import signal

import pytest
from browsers import CLIENT_LIMIT_S, ENGINE_HANG, DriverKeeper, VirtualDisplay, webkit_driver

pytestmark = pytest.mark.timeout(180)


def test_a_driver_that_stops_answering_is_replaced(virtual_display: VirtualDisplay) -> None:
    keeper = DriverKeeper("WebKitGTK's WebKitWebDriver", lambda: webkit_driver(virtual_display))
    try:
        first = keeper.get()
        assert keeper.get() is first  # a healthy driver is kept
        assert first.command_executor.client_config.timeout == CLIENT_LIMIT_S
        hung = first.service.process
        os.kill(hung.pid, signal.SIGSTOP)  # alive, but answers nothing: what a hang looks like

        second = keeper.get()

        assert second is not first and keeper.restarts == 1
        assert hung.wait(10) == -signal.SIGKILL
        assert second.execute_script("return 6 * 7;") == 42
    finally:
        keeper.close()


def test_webkit_tests_run_again_once_on_an_engine_hang_and_on_nothing_else(
    webkit: object, request: pytest.FixtureRequest
) -> None:
    marker = request.node.get_closest_marker("flaky")
    assert marker is not None
    assert marker.kwargs == {"reruns": 1, "only_rerun": [ENGINE_HANG]}


def test_other_tests_are_not_run_again(request: pytest.FixtureRequest) -> None:
    assert request.node.get_closest_marker("flaky") is None
