"""Hostile and careless clients for `dcl-hil serve lidar|encoders`, and the soak that runs them
against served devices between well-behaved clients (used by tests/test_serve_soak.py and
benchmarks/bench_serve.py). Loopback only; every socket and pty is closed before returning."""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import random
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import serial

from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar import RPLidar

REPO = pathlib.Path(__file__).resolve().parents[1]

# Telnet input pyserial's PortManager raised on (or buffered without bound), as (name, bytes)
MALFORMED = (
    ("se_without_sb", b"\xff\xf0"),
    ("short_baud", b"\xff\xfa\x2c\x01\xff\xf0"),
    ("short_parity", b"\xff\xfa\x2c\x03\xff\xf0"),
    ("bad_parity", b"\xff\xfa\x2c\x03\x09\xff\xf0"),
    ("bad_stopbits", b"\xff\xfa\x2c\x04\x07\xff\xf0"),
    ("short_linestate_mask", b"\xff\xfa\x2c\x0a\xff\xf0"),
    ("short_modemstate_mask", b"\xff\xfa\x2c\x0b\xff\xf0"),
    ("oversized", b"\xff\xfa\x2c\x01" + bytes(range(200)) + b"\xff\xf0"),
)
BAUD_ONE = b"\xff\xfa\x2c\x01\x00\x00\x00\x01\xff\xf0"  # well formed, a rate no adapter takes
HALF = {"lidar": (b"\xa5", b"\xa5\x82\x05", b"\xa5\xf0\x02"), "md49": (b"\x00", b"\x00\x31")}
SCAN = {"lidar": b"\xa5\x20", "md49": b"\x00\x25"}


def rss_bytes(pid: int) -> int:
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


class Server:
    """`dcl-hil serve TARGET …` in a subprocess: its endpoints, RSS, and counters on exit."""

    def __init__(self, tmp: pathlib.Path, target: str, *args: str) -> None:
        self.name = "lidar" if target == "lidar" else "md49"
        ports = tmp / f"{target}.json"
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        cmd = [sys.executable, "-m", "dcl_hil", "serve", target, "--ports-file", str(ports), *args]
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, cwd=tmp
        )
        deadline = time.monotonic() + 20
        while not ports.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.proc.kill()
                raise RuntimeError(f"serve {target} did not start: {self.proc.stderr.read()!r}")
            time.sleep(0.05)
        urls = json.loads(ports.read_text())[self.name]
        self.pty = urls["pty"]
        self.url = urls["rfc2217"]
        self.addr = ("127.0.0.1", int(self.url.rsplit(":", 1)[1]))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def rss(self) -> int:
        return rss_bytes(self.proc.pid)

    def stop(self) -> tuple[int, dict]:
        """SIGTERM; (exit code, counters the server printed)."""
        self.proc.terminate()
        _, err = self.proc.communicate(timeout=10)
        stats = {}
        for line in err.decode().splitlines():
            if line.startswith('{"stats"'):
                stats = json.loads(line)["stats"][self.name]
        return self.proc.returncode, stats


# -- abusive clients: each opens one connection (or pty session), misbehaves and leaves -----------
def _connect(addr) -> socket.socket:
    return socket.create_connection(addr, timeout=5)


def probe(srv: Server, rng: random.Random) -> str:
    _connect(srv.addr).close()
    return "probe"


def reset_probe(srv: Server, rng: random.Random) -> str:
    s = _connect(srv.addr)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.close()  # RST instead of FIN
    return "reset_probe"


def telnet_malformed(srv: Server, rng: random.Random) -> str:
    _, data = rng.choice(MALFORMED)
    with _connect(srv.addr) as s:
        s.sendall(data)
    return "malformed"


def telnet_bad_baud(srv: Server, rng: random.Random) -> str:
    with _connect(srv.addr) as s:
        s.sendall(BAUD_ONE)
    return "bad_baud"


def random_bytes(srv: Server, rng: random.Random) -> str:
    n = 65536 if rng.random() < 0.05 else rng.randrange(1, 4096)
    with _connect(srv.addr) as s:
        s.sendall(rng.randbytes(n))
    return "random"


def half_request(srv: Server, rng: random.Random) -> str:
    with _connect(srv.addr) as s:
        s.sendall(rng.choice(HALF[srv.name]))
    return "half"


def mid_scan_disconnect(srv: Server, rng: random.Random) -> str:
    s = _connect(srv.addr)
    s.sendall(SCAN[srv.name])
    time.sleep(rng.uniform(0.0, 0.02))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.close()
    return "mid_scan"


def never_reads(srv: Server, rng: random.Random) -> str:
    with _connect(srv.addr) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.sendall(SCAN[srv.name] * 4)
        time.sleep(0.05)
    return "never_reads"


def busy_port_retry(srv: Server, rng: random.Random) -> str:
    """A holder, a second client that gives up while it holds, then the holder leaves."""
    with _connect(srv.addr) as holder:
        holder.sendall(b"\xff\xfb\x03")  # something of a Telnet client
        _connect(srv.addr).close()
        time.sleep(0.002)
    return "busy_retry"


def pty_garbage(srv: Server, rng: random.Random) -> str:
    fd = os.open(srv.pty, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        data = rng.choice((rng.randbytes(rng.randrange(1, 512)), rng.choice(HALF[srv.name])))
        with contextlib.suppress(BlockingIOError):
            os.write(fd, data)
    finally:
        os.close(fd)
    return "pty_garbage"


ABUSE = (
    probe,
    reset_probe,
    telnet_malformed,
    telnet_bad_baud,
    random_bytes,
    half_request,
    mid_scan_disconnect,
    never_reads,
    busy_port_retry,
    pty_garbage,
)
QUIET = (probe, reset_probe, telnet_malformed, busy_port_retry)  # touch no device: run alongside


# -- well-behaved clients -------------------------------------------------------------------------
def _open(target: str, baudrate: int) -> serial.SerialBase:
    return serial.serial_for_url(target, baudrate=baudrate, timeout=0.05)


def lidar_client(target: str) -> None:
    """GET_INFO, GET_HEALTH and one revolution, after voiding what an earlier host left half sent.

    Any request a previous host left unfinished takes at most 256 more bytes (§2.1 framing), so
    260 zeros complete or void it, as a careful host does; STOP ends a scan someone left running.
    """
    port = _open(target, 115200)
    try:
        port.write(bytes(260) + b"\xa5\x25")
        time.sleep(0.06)
        port.reset_input_buffer()
        with RPLidar(port, timeout=1.0) as lidar:
            info = lidar.info()
            assert info.model == 0x28, info
            assert lidar.health().status == 0
            lidar.start_scan("Standard")
            scan = next(iter(lidar.iter_scans(1)))
            assert len(scan.t) > 150 and scan.rejected_bytes == 0, scan
    finally:
        port.close()


def md49_client(target: str) -> None:
    """GET ENCODERS twice (the driver retries a reply an earlier host's half command ate).

    Abusers' bytes may have set any speed, so only the replies' framing and order are checked.
    """
    with MD49(target, timeout=0.1) as md49:
        first = md49.read_encoders()
        second = md49.read_encoders()
    assert second.device_time > first.device_time, (first, second)


# -- the soak -------------------------------------------------------------------------------------
@dataclass
class SoakResult:
    abusive: Counter = field(default_factory=Counter)  # connections by "server.kind"
    good: int = 0
    failures: list[str] = field(default_factory=list)
    deaths: list[str] = field(default_factory=list)
    rss_growth: dict[str, int] = field(default_factory=dict)
    stats: dict[str, dict] = field(default_factory=dict)
    exit_codes: dict[str, int] = field(default_factory=dict)

    @property
    def abusive_total(self) -> int:
        return sum(self.abusive.values())

    def of(self, server: str, *kinds: str) -> int:
        return sum(self.abusive[f"{server}.{k}"] for k in kinds)


_COUNT = threading.Lock()


def _batch(servers: list[Server], rng: random.Random, seconds: float, kinds, result) -> None:
    end = time.monotonic() + seconds
    while True:
        srv = rng.choice(servers)
        kind = rng.choice(kinds)(srv, rng)
        with _COUNT:
            result.abusive[f"{srv.name}.{kind}"] += 2 if kind == "busy_retry" else 1
        if time.monotonic() >= end:
            return


def _quiet(servers, rng: random.Random, stop: threading.Event, result: SoakResult) -> None:
    while not stop.is_set():
        _batch(servers, rng, 0.0, QUIET, result)
        time.sleep(0.005)


def soak(tmp: pathlib.Path, duration: float, *, batch_s: float = 2.0, seed: int = 0) -> SoakResult:
    """Abuse a lidar and an encoders server for at most about `duration` s of wall time (start and
    stop included); well-behaved clients of every endpoint between the batches, with quiet abuse
    (probes, Telnet garbage) alongside them."""
    end = time.monotonic() + duration
    rng = random.Random(seed)
    lidar = Server(tmp, "lidar")
    md49 = Server(tmp, "encoders", "--md49", "--speed", "0.2,0.3")
    servers = [lidar, md49]
    result = SoakResult()
    goods = [
        (lidar, lambda: lidar_client(lidar.url)),
        (lidar, lambda: lidar_client(lidar.pty)),
        (md49, lambda: md49_client(md49.url)),
        (md49, lambda: md49_client(md49.pty)),
    ]

    def run_goods() -> None:
        for srv, client in goods:
            try:
                client()
                result.good += 1
            except Exception as exc:  # a wrong or missing answer is a soak failure, not a crash
                result.failures.append(f"{srv.name}: {type(exc).__name__}: {exc}")

    try:
        started = time.monotonic()
        run_goods()  # warm: imports done, buffers grown once
        round_s = time.monotonic() - started + batch_s
        rss0 = {s.name: s.rss() for s in servers}
        while time.monotonic() + round_s + 1.0 < end:
            _batch(servers, rng, batch_s, ABUSE, result)
            stop = threading.Event()
            thread = threading.Thread(
                target=_quiet,
                args=(servers, random.Random(rng.random()), stop, result),
                daemon=True,
            )
            thread.start()
            run_goods()
            stop.set()
            thread.join(10)
            result.deaths += [s.name for s in servers if not s.alive()]
            if result.deaths:
                break
        time.sleep(0.2)  # let the servers drain the last connections
        result.rss_growth = {s.name: s.rss() - rss0[s.name] for s in servers if s.alive()}
    finally:
        for srv in servers:
            if srv.alive():
                result.exit_codes[srv.name], result.stats[srv.name] = srv.stop()
            else:
                result.deaths.append(srv.name)
    return result
