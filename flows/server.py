"""A Prefect server on loopback for the length of a run (the demo, the integration tests).

``prefect server start`` as a subprocess in its own process group, with its own
``PREFECT_HOME`` (database, logs) so it touches nothing of the user's; stopped, with every
child, when the block ends.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

from flows import QUIET
from flows.executables import console_script


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def prefect_executable() -> list[str]:
    return console_script("prefect", "prefect")


def server_env(home: str | Path, api_url: str | None = None) -> dict:
    """The environment of a process that talks to (or is) this server."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    env |= QUIET | {"PREFECT_HOME": str(home)}
    if api_url:
        env["PREFECT_API_URL"] = api_url
    return env


def wait_healthy(api_url: str, proc: subprocess.Popen, log: Path, timeout_s: float = 180.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"prefect server exited with {proc.returncode}: {_tail(log)}")
        try:
            with urllib.request.urlopen(f"{api_url}/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise RuntimeError(f"prefect server did not answer on {api_url} within {timeout_s:.0f} s: {_tail(log)}")


def stop(proc: subprocess.Popen, grace_s: float = 20.0) -> None:
    """SIGTERM to the whole process group, SIGKILL after ``grace_s``."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass


@contextmanager
def local_server(home: str | Path, host: str = "127.0.0.1", port: int | None = None):
    """Yields the API URL (``http://127.0.0.1:PORT/api``) of a fresh server; its log is
    ``HOME/server.log``."""
    home = Path(home)
    home.mkdir(parents=True, exist_ok=True)
    port = port or free_port(host)
    api_url = f"http://{host}:{port}/api"
    log = home / "server.log"
    with open(log, "ab") as fh:
        proc = subprocess.Popen([*prefect_executable(), "server", "start", "--host", host, "--port", str(port)],
                                stdout=fh, stderr=subprocess.STDOUT, env=server_env(home), start_new_session=True)
    try:
        wait_healthy(api_url, proc, log)
        yield api_url
    finally:
        stop(proc)


def drain_prefect_clients(timeout_s: float = 30.0) -> None:
    """Send this process's queued logs and events before the server goes away (otherwise
    they are sent at exit, to a server that is gone, and each batch prints an error)."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    APILogWorker.drain_all(timeout=timeout_s)
    EventsWorker.drain_all(timeout=timeout_s)


def _tail(log: Path, lines: int = 15) -> str:
    try:
        return " | ".join(log.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"
