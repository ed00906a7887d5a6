"""``uarr up`` with the rerun viewer: every process started for it (the bridge and the ``rerun`` server binary)
goes with the launcher — on a normal stop, on SIGTERM and when the launcher is SIGKILLed — and its ports are
free again for the next run (issue 16: the server outlived the launcher and the next viewer failed)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import time
from pathlib import Path

import pytest

from uarr.deploy.harness import Watch, free_port, start_stack, stop_stack
from uarr.deploy.test_launcher import alive, wait_up

pytestmark = pytest.mark.viewers  # the whole stack with rerun, three times: the marked job .ci/run runs


def descendants(pid: int) -> dict[int, str]:
    """Every process below ``pid`` (Linux ``/proc``): pid -> command line."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                parent[int(d)] = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
    out: dict[int, str] = {}
    todo = [pid]
    while todo:
        p = todo.pop()
        for child, ppid in parent.items():
            if ppid == p and child not in out:
                try:
                    out[child] = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                except OSError:
                    out[child] = "?"
                todo.append(child)
    return out


def port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def wait_for(cond: object, what: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "SIGKILL"])
def test_every_rerun_viewer_process_dies_with_the_launcher_and_frees_its_ports(how: str) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    web, grpc = free_port(), free_port()
    args = ["--realtime", "--no-web", "--rerun-port", str(web), "--rerun-grpc-port", str(grpc)]
    proc = start_stack(args, endpoint=endpoint, viewers=True)
    watch = Watch(endpoint)
    try:
        watch.open()
        wait_up(watch)
        wait_for(lambda: not port_free(grpc) and not port_free(web), "the rerun server's ports")
        below = descendants(proc.pid)
        assert any("rerun" in cmd and "--serve-web" in cmd for cmd in below.values()), below
        proc.send_signal(getattr(signal, how))
        rc, out = stop_stack(proc, timeout_s=15)
    finally:
        watch.close()
        if proc.poll() is None:
            proc.kill()
    assert rc == (-signal.SIGKILL if how == "SIGKILL" else 130), out[-2000:]

    def all_gone() -> bool:
        return not [p for p in below if alive(p)]

    wait_for(all_gone, "every process of the run to end", timeout_s=20.0)
    wait_for(lambda: port_free(grpc) and port_free(web), "the viewer's ports to be free", timeout_s=20.0)
