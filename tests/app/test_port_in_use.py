"""``tdbm serve``, ``tdbm demo`` and ``tdbm study simulate`` on a port another program listens
on: one line naming the port and ``--port``, exit 1, and not one connection to that program
(the demo once went on to send its simulated raters to whatever server held its port)."""

from __future__ import annotations

import errno
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from app.cli import cli
from app.server import listen_on
from app.settings import get_settings


@pytest.fixture
def occupied() -> Iterator[socket.socket]:
    """Another program's server: a real socket listening on 127.0.0.1 (port chosen by the
    system), which nothing in the test accepts on."""
    other = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    other.bind(("127.0.0.1", 0))
    other.listen(8)
    other.setblocking(False)
    yield other
    other.close()


@pytest.fixture
def env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TDBM_DATABASE_URL", f"sqlite:///{tmp_path / 'tdbm.db'}")
    monkeypatch.setenv("TDBM_ADMIN_TOKEN", "t" * 40)
    get_settings.cache_clear()
    CliRunner().invoke(cli, ["db", "upgrade"])
    yield
    get_settings.cache_clear()


def _no_connection_reached(other: socket.socket) -> bool:
    try:
        conn, _ = other.accept()
    except BlockingIOError:
        return True
    conn.close()
    return False


@pytest.mark.usefixtures("env")
@pytest.mark.parametrize(
    "command",
    [
        ["serve"],
        ["serve", "--workers", "2"],
        ["demo", "--out", "demo_out"],
        ["study", "simulate", "--out", "study_out"],
    ],
)
def test_a_taken_port_is_one_line_and_no_connection(
    occupied: socket.socket, tmp_path: Path, command: list[str]
) -> None:
    port = occupied.getsockname()[1]
    r = CliRunner().invoke(cli, [*command, "--port", str(port)])
    assert r.exit_code == 1, r.output
    assert r.output.strip().splitlines() == [
        f"error: port {port} is in use by another program: choose another with --port"
    ]
    assert _no_connection_reached(occupied)
    # It stopped before its work: the demo rendered nothing, the study simulated nothing.
    assert not (tmp_path / "demo_out").exists() and not (tmp_path / "study_out").exists()


def test_listen_on_holds_the_port_and_hands_it_over_listening() -> None:
    sock = listen_on("127.0.0.1", 0)
    try:
        port = sock.getsockname()[1]
        with pytest.raises(OSError) as info:
            listen_on("127.0.0.1", port)  # a second server (even with SO_REUSEADDR) cannot
        assert info.value.errno == errno.EADDRINUSE
        # A client can connect before the server serves: the connection waits in the backlog.
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            pass
    finally:
        sock.close()
