"""`--scheduler` at an address where no Dask scheduler answers ends in bounded time (issue 22,
B15): a port that accepts and never speaks, an HTTP server and a closed port, each a real
listener of this test; `sweep run` exits 2 within cluster.connect_timeout (plus the margin
and the process start) with one line naming the address, and leaves no store behind."""

from __future__ import annotations

import http.server
import socket
import subprocess
import threading
import time

import pytest

from tests._cli import env, sweep_command
from tests._configs import small_sweep

#: the connect timeout the test gives (s); the default is cluster.connect_timeout's
TIMEOUT_S = 3
#: what a `sweep run` may take beyond the timeout: its start (imports) and the probe's margin
SLACK_S = 45


class Quiet(http.server.BaseHTTPRequestHandler):
    """An HTTP server that answers every request with its error page, and logs nothing."""

    def log_message(self, *args) -> None:
        pass


@pytest.fixture
def listeners():
    """Addresses of a silent port (accepts, holds, never writes), an HTTP server and a closed
    port, all on 127.0.0.1."""
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(16)
    silent.settimeout(0.1)
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        while not stop.is_set():
            try:
                held.append(silent.accept()[0])
            except OSError:  # the accept timeout: look at stop again
                pass

    web = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))
    closed_port = closed.getsockname()[1]
    closed.close()  # nothing listens there any more
    threads = [threading.Thread(target=accept, daemon=True),
               threading.Thread(target=web.serve_forever, daemon=True)]  # fmt: skip
    for t in threads:
        t.start()
    yield {
        "silent": f"tcp://127.0.0.1:{silent.getsockname()[1]}",
        "http": f"tcp://127.0.0.1:{web.server_address[1]}",
        "closed": f"tcp://127.0.0.1:{closed_port}",
    }
    stop.set()
    web.shutdown()
    web.server_close()
    for conn in held:
        conn.close()
    silent.close()


def test_a_wrong_scheduler_address_ends_in_bounded_time_with_exit_2(listeners, tmp_path):
    (tmp_path / "c.toml").write_text(small_sweep(t_end=3.0))
    procs, ended, t0 = {}, {}, time.monotonic()
    for name, address in listeners.items():
        procs[name] = subprocess.Popen(
            [*sweep_command(), "run", "c.toml", "-o", f"{name}.zarr", "--scheduler", address,
             "--set", f"cluster.connect_timeout={TIMEOUT_S}", "-q"],
            cwd=tmp_path, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
    while len(ended) < len(procs) and time.monotonic() - t0 < TIMEOUT_S + SLACK_S + 60:
        for name, proc in procs.items():
            if name not in ended and proc.poll() is not None:
                ended[name] = time.monotonic() - t0
        time.sleep(0.05)
    for name, proc in procs.items():
        if name not in ended:
            proc.kill()
    outputs = {name: proc.communicate() for name, proc in procs.items()}
    assert set(ended) == set(procs), f"still connecting after {time.monotonic() - t0:.0f} s"
    for name, (out, err) in outputs.items():
        address = listeners[name]
        assert procs[name].returncode == 2, (name, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and address in lines[0], (name, err)
        assert lines[0].startswith("sweep run: error: "), (name, err)
        assert ended[name] < TIMEOUT_S + SLACK_S, (name, ended)
        assert not (tmp_path / f"{name}.zarr").exists(), name
    assert "accepted the connection" in outputs["silent"][1], outputs["silent"][1]
    assert "cannot connect" in outputs["closed"][1], outputs["closed"][1]
