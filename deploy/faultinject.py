"""Fault injection from outside the services (issue 16), for tests and benchmarks (``bench/faults.py``,
``tests/test_faults.py``); no service imports it. The receive-side faults (delay, loss, skew, ...) are
:mod:`uarr.shared.faultlayer`'s; these are the others:

- :class:`Hostile`: a broken or hostile zenoh client on the stack's endpoint (client mode, multicast scouting
  off) putting chosen payloads on chosen keys: stale / future stamps, foreign sources, duplicate or reordered
  sequence numbers, wrong types, NaN (raw msgpack: the encoder refuses it), garbage, floods, 1 MB payloads;
  a bus-off error frame on the simulated CAN bus (``can/<channel>``);
- process faults on the services ``uarr up`` started: :func:`service_pids`, :func:`kill`, :func:`stall`
  (SIGSTOP, then SIGCONT after N ms);
- :class:`Router`: a zenoh router in its own process (router mode, as a site router), to stop and restart;
- :class:`Partition`: a remote viewer in a network namespace of its own, behind a veth pair on a private /30
  (made here, always torn down), whose link goes down and up; no address outside loopback and that /30 is used;
- :class:`DiskFull`: a small tmpfs for the recorder (``mount -t tmpfs -o size=2m``), unmounted after;
- :func:`bench_topology` and ``python -m uarr.deploy.faultinject up --topology FILE -- <uarr up args>``: the
  stack with services restarted after a kill, so that what a death leaves behind can be watched.

Command line (the processes the classes start)::

    python -m uarr.deploy.faultinject router --listen tcp/127.0.0.1:7450 --connect tcp/127.0.0.1:7447
    python -m uarr.deploy.faultinject viewer --connect tcp/10.254.77.1:7450 --key state   # one line per sample
    python -m uarr.deploy.faultinject up --topology T.toml --set 'sim:scenario="f.toml"' -- --no-viewers --endpoint E
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import functools
import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgpack
import zenoh

from uarr.deploy.harness import child_pids
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import decode_any, encode
from uarr.shared.messages import CanFrame, Message, MissionReply, MissionRequest, SpeedCommand, SteeringCommand
from uarr.shared.topics import Keys

CAN_ERR_BUSOFF = 0x040  # linux/can/error.h; services/canbridge/service.py reads the same bit
SERVICES = ("sim", "sensing", "estimator", "control", "canbridge", "recorder")


def open_client(endpoint: str, *, timeout_s: float = 20.0) -> zenoh.Session:
    """A client-mode session on ``endpoint`` (multicast scouting off), retried until the endpoint is up."""
    cfg = zenoh_config(BusConfig(mode="client", connect=(endpoint,)))
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(cfg)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


# ---------------------------------------------------------------------------------------------- payloads


def raw(tag: str, **fields: Any) -> bytes:
    """A msgpack map with the ``type`` tag and the fields as given: NaN, wrong types, anything."""
    out: bytes = msgpack.packb({"type": tag, **fields}, use_bin_type=True)
    return out


def garbage(n_bytes: int, *, seed: int = 0) -> bytes:
    return random.Random(seed).randbytes(n_bytes)


def padded(msg: Message, n_bytes: int) -> bytes:
    """``msg`` as a valid map grown to ~``n_bytes`` by an unknown ``pad`` field (readers ignore unknown fields)."""
    body = msgpack.unpackb(encode(msg))
    body["pad"] = bytes(max(n_bytes - 200, 0))
    out: bytes = msgpack.packb(body, use_bin_type=True)
    return out


def steering(value_rad: float, *, stamp_ns: int, seq: int, source: str = "control") -> SteeringCommand:
    return SteeringCommand(
        stamp_ns=stamp_ns, source=source, seq=seq, steer_wheel_rad=value_rad, input_stamp_ns=stamp_ns
    )


def speed(value_mps: float, *, stamp_ns: int, seq: int, source: str = "control") -> SpeedCommand:
    return SpeedCommand(stamp_ns=stamp_ns, source=source, seq=seq, speed_mps=value_mps, input_stamp_ns=stamp_ns)


def bus_off_frame(*, channel: str = "sim", seq: int = 0) -> bytes:
    """A bus-off error frame as the zenoh CAN bus carries it (``CanFrame`` with ``is_error_frame``)."""
    return encode(CanFrame(stamp_ns=time.monotonic_ns(), source="faultinject", seq=seq, arbitration_id=CAN_ERR_BUSOFF,
                           data=bytes(8), is_error_frame=True, channel=channel))  # fmt: skip


class Hostile:
    """A hostile or broken client: puts whatever it is given on ``uarr/<vehicle>/<rel>``."""

    def __init__(self, endpoint: str, *, vehicle: str = "roller1") -> None:
        self.keys = Keys(vehicle)
        self.session = open_client(endpoint)
        self.sent = 0

    def put(self, rel: str, payload: bytes) -> None:
        self.session.put(self.keys.key(rel), payload)
        self.sent += 1

    def put_msg(self, rel: str, msg: Message) -> None:
        self.put(rel, encode(msg))

    def flood(self, rel: str, make: Callable[[int], bytes], *, rate_hz: float, duration_s: float) -> int:
        """``make(i)`` put at ``rate_hz`` for ``duration_s`` (paced, blocking); the number put."""
        t0 = time.monotonic()
        i = 0
        while (now := time.monotonic()) - t0 < duration_s:
            self.put(rel, make(i))
            i += 1
            pause = t0 + i / rate_hz - now
            if pause > 0:
                time.sleep(pause)
        return i

    def call(self, rel: str, req: MissionRequest, *, timeout_s: float = 3.0) -> MissionReply | None:
        """A mission-style query (``mission/<action>``, ``canbridge/rearm``); its reply, or None."""
        for r in self.session.get(self.keys.key(rel), payload=encode(req), timeout=timeout_s):
            if r.ok is not None:
                msg = decode_any(r.ok.payload.to_bytes())
                if isinstance(msg, MissionReply):
                    return msg
        return None

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.session.close()  # type: ignore[no-untyped-call]


# -------------------------------------------------------------------------------------- process faults


def service_pids(launcher_pid: int) -> dict[str, int]:
    """The services ``uarr up`` (pid ``launcher_pid``) started: name -> pid (viewers left out)."""
    out = {}
    for pid, cmd in child_pids(launcher_pid).items():
        m = re.search(r"uarr\.services\.(\w+)\.service", cmd)
        if m:
            out[m.group(1)] = pid
    return out


def rss_kb(pid: int) -> int | None:
    """Resident set size of ``pid`` [kB] (``VmRSS`` of ``/proc/<pid>/status``); None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def kill(pid: int) -> None:
    os.kill(pid, signal.SIGKILL)


def stall(pid: int, duration_s: float) -> None:
    """Stop ``pid`` for ``duration_s`` (SIGSTOP, SIGCONT): a stalled process (swapping, a hung driver)."""
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(duration_s)
    finally:
        os.kill(pid, signal.SIGCONT)


def bench_topology(dst: Path, *, restart: Sequence[str] = ("sensing", "estimator", "control", "canbridge")) -> Path:
    """A copy of the shipped topology whose ``restart`` services come back after a death (once or twice), so
    that a kill is watched on a plant that goes on (the shipped one ends the run). The simulator's death
    still ends a scenario run (the launcher's rule)."""
    from uarr.deploy.launcher import TOPOLOGY

    text = TOPOLOGY.read_text()
    for name in restart:
        pat = rf'(\[services\.{name}\]\nmodule = "[^"]+"\n)restart = "never"'
        text, n = re.subn(pat, r'\1restart = "on-failure"\nmax_restarts = 2', text)
        if n != 1:
            raise ValueError(f"topology: no restart line for {name}")
    tomllib.loads(text)
    dst.write_text(text)
    return dst


def up_command(topology: Path, sets: Sequence[str] = ()) -> tuple[str, ...]:
    """The interpreter's arguments that start ``uarr up`` through this module with ``topology`` and the services'
    extra ``--set`` items (``SERVICE:FIELD=VALUE``); ``uarr up``'s own arguments follow them."""
    return ("-m", "uarr.deploy.faultinject", "up", "--topology", str(topology), *(f"--set={s}" for s in sets), "--")


RESTART_DELAY_S = 3.0  # a restarted service starts this much later: its start-up does not compete for the CPU


def _up(
    topology: str, args: Sequence[str], *, extra: Sequence[str] = (), restart_delay_s: float = RESTART_DELAY_S
) -> int:
    """``uarr up ARGS`` with ``topology`` and the services' extra ``--set`` items (``SERVICE:FIELD=VALUE``); a
    service the launcher restarts sleeps ``restart_delay_s`` first (its start-up's CPU would otherwise delay the
    survivors while what the death leaves behind is measured)."""
    from uarr.deploy import cli, launcher

    sets: dict[str, tuple[str, ...]] = {}
    for item in extra:
        svc, _, kv = item.partition(":")
        sets[svc] = (*sets.get(svc, ()), kv)
    launcher.UpOptions = functools.partial(  # type: ignore[misc,assignment]
        launcher.UpOptions, topology=Path(topology), extra=sets
    )
    popen, started = subprocess.Popen, set()

    def delayed_restart(argv: Any, *a: Any, **kw: Any) -> Any:
        key = tuple(argv) if isinstance(argv, list | tuple) else (argv,)
        if key in started and isinstance(argv, list) and argv[:2] == [sys.executable, "-m"]:
            code = f"import os,sys,time; time.sleep({restart_delay_s}); os.execv(sys.executable, [sys.executable, *sys.argv[1:]])"  # noqa: E501
            argv = [sys.executable, "-c", code, *argv[1:]]
        started.add(key)
        return popen(argv, *a, **kw)

    subprocess.Popen = delayed_restart  # type: ignore[misc,assignment]
    return cli.main(["up", *args])


# ----------------------------------------------------------------------------------------------- router


class Router:
    """A zenoh router in a process of its own (listen on ``listen``, linked to the stack on ``connect``)."""

    def __init__(self, *, listen: str, connect: str) -> None:
        self.listen, self.connect = listen, connect
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        argv = [sys.executable, "-m", "uarr.deploy.faultinject", "router", "--listen", self.listen]
        self.proc = subprocess.Popen([*argv, "--connect", self.connect], stdout=subprocess.DEVNULL)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.proc = None

    def restart(self, *, down_s: float = 0.5) -> None:
        self.stop()
        time.sleep(down_s)
        self.start()


def _router(listen: str, connect: str) -> int:
    cfg = zenoh_config(BusConfig(mode="router", connect=(connect,), listen=(listen,)))
    # uarr up's hub is a peer, which forwards only its own samples to a router: the router links to every
    # service (peers, on loopback) it learns of by gossip, as the vehicle's services join its router directly
    cfg.insert_json5("scouting/gossip/autoconnect", json.dumps({"router": ["peer"], "peer": ["router", "peer"]}))
    session = zenoh.open(cfg)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with contextlib.suppress(KeyboardInterrupt):
        stop.wait()
    session.close()  # type: ignore[no-untyped-call]
    return 0


# -------------------------------------------------------------------------------------------- partition


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


class Partition:
    """A network namespace for a remote viewer, linked to this host by a veth pair on the private /30
    ``10.254.<n>.0/30`` (host .1, viewer .2). :meth:`down` / :meth:`up` cut and restore the link. Torn down on
    :meth:`close` (and at exit). Needs root (``ip netns``)."""

    def __init__(self, *, subnet: int | None = None) -> None:
        tag = os.getpid() % 10_000
        self.ns = f"uarrf{tag}"
        self.host_if, self.peer_if = f"uf{tag}h", f"uf{tag}v"
        n = subnet if subnet is not None else 16 + tag % 200
        self.host_ip, self.peer_ip = f"10.254.{n}.1", f"10.254.{n}.2"
        self._open = False
        try:
            _ip("netns", "add", self.ns)
            self._open = True
            atexit.register(self.close)
            _ip("link", "add", self.host_if, "type", "veth", "peer", "name", self.peer_if)
            _ip("link", "set", self.peer_if, "netns", self.ns)
            _ip("addr", "add", f"{self.host_ip}/30", "dev", self.host_if)
            _ip("link", "set", self.host_if, "up")
            _ip("-n", self.ns, "addr", "add", f"{self.peer_ip}/30", "dev", self.peer_if)
            _ip("-n", self.ns, "link", "set", self.peer_if, "up")
            _ip("-n", self.ns, "link", "set", "lo", "up")
        except BaseException:
            self.close()
            raise

    def down(self) -> None:
        _ip("link", "set", self.host_if, "down")

    def up(self) -> None:
        _ip("link", "set", self.host_if, "up")

    def run(self, argv: Sequence[str], **kw: Any) -> subprocess.Popen[str]:
        """A process inside the namespace (it sees only its loopback and the /30)."""
        return subprocess.Popen(["ip", "netns", "exec", self.ns, *argv], text=True, **kw)

    def close(self) -> None:
        if not self._open:
            return
        self._open = False
        with contextlib.suppress(Exception):
            _ip("link", "del", self.host_if)  # deletes its peer too
        with contextlib.suppress(Exception):
            _ip("netns", "del", self.ns)


class ViewerProbe:
    """A remote viewer's stand-in: a client session (in a :class:`Partition` or not) on ``connect`` that
    prints the monotonic receive time of every sample on ``key``; the lines are collected here."""

    def __init__(self, connect: str, *, key: str = "state", partition: Partition | None = None) -> None:
        argv = [sys.executable, "-m", "uarr.deploy.faultinject", "viewer", "--connect", connect, "--key", key]
        kw: dict[str, Any] = {"stdout": subprocess.PIPE, "stderr": subprocess.DEVNULL}
        self.proc = partition.run(argv, **kw) if partition is not None else subprocess.Popen(argv, text=True, **kw)
        self.rx_ns: list[int] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with contextlib.suppress(ValueError):
                self.rx_ns.append(int(line))

    def since(self, t_ns: int) -> list[int]:
        return [t for t in list(self.rx_ns) if t >= t_ns]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self._reader.join(timeout=2.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def _viewer(connect: str, key: str) -> int:
    session = open_client(connect, timeout_s=60.0)

    def on_sample(_s: zenoh.Sample) -> None:
        sys.stdout.write(f"{time.monotonic_ns()}\n")
        sys.stdout.flush()

    sub = session.declare_subscriber(Keys().key(key), on_sample)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with contextlib.suppress(KeyboardInterrupt):
        stop.wait()
    sub.undeclare()  # type: ignore[no-untyped-call]
    session.close()  # type: ignore[no-untyped-call]
    return 0


# -------------------------------------------------------------------------------------------- disk full


class DiskFull:
    """A ``size``-byte tmpfs on ``directory`` (root): the recorder's disk, full after a few seconds."""

    def __init__(self, directory: Path, *, size: str = "2m") -> None:
        self.directory = directory
        directory.mkdir(parents=True, exist_ok=True)
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(directory)], check=True)
        self._mounted = True
        atexit.register(self.close)

    def free_bytes(self) -> int:
        st = os.statvfs(self.directory)
        return st.f_bavail * st.f_frsize

    def close(self) -> None:
        if self._mounted:
            self._mounted = False
            r = subprocess.run(["umount", str(self.directory)], capture_output=True)
            if r.returncode != 0:
                subprocess.run(["umount", "-l", str(self.directory)], capture_output=True)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m uarr.deploy.faultinject", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("router", help="a zenoh router (router mode) until SIGTERM")
    r.add_argument("--listen", required=True)
    r.add_argument("--connect", required=True)
    v = sub.add_parser("viewer", help="print the monotonic receive time [ns] of every sample on KEY")
    v.add_argument("--connect", required=True)
    v.add_argument("--key", default="state")
    u = sub.add_parser("up", help="uarr up with another topology file")
    u.add_argument("--topology", required=True)
    u.add_argument("--set", dest="extra", action="append", default=[], help="SERVICE:FIELD=VALUE (repeatable)")
    u.add_argument("rest", nargs=argparse.REMAINDER)
    a = p.parse_args(argv)
    if a.cmd == "router":
        return _router(a.listen, a.connect)
    if a.cmd == "viewer":
        return _viewer(a.connect, a.key)
    rest = a.rest[1:] if a.rest[:1] == ["--"] else a.rest
    return _up(a.topology, rest, extra=a.extra)


if __name__ == "__main__":
    raise SystemExit(main())
