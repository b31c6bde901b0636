"""Process and link helpers shared by the tests and the benchmarks.

A simulated vehicle in its own process (``quadpayload sim``) or in a thread, the bridge CLI, a
pymavlink client speaking the project dialect, bounded receive and drain loops. Everything runs
over real loopback UDP sockets on ports chosen free at run time; every wait is bounded. The
benchmarks import these from here, never from tests/ (import-linter holds that); tests/
bridge_harness.py and tests/vehicle_support.py re-export them for the tests.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from quadpayload.sim.vehicle.flight_controller import Spawn
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from quadpayload.sim.wire.dialect import mavlink as qp
from quadpayload.sim.wire.dialect import register_with_mavutil

ROOT = Path(__file__).resolve().parents[1]
MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def free_udp_port() -> int:
    """A UDP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "quadpayload.bridge.cli", *args]


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Terminate ``proc`` if it still runs; kill it if it has not exited after ``timeout_s``."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout_s)


class VehicleProcess:
    """``quadpayload sim`` in its own process, sending to the given UDP ports."""

    def __init__(self, ports: list[int], *extra: str, log_path: Path | None = None) -> None:
        links = [a for p in ports for a in ("--link", f"udpout:127.0.0.1:{p}")]
        self.log = open(log_path or os.devnull, "w")  # noqa: SIM115 - closed in stop()
        # --truth: the bridge reads PAYLOAD_STATE until its estimator lands (issue 15).
        self.proc = subprocess.Popen(cli("sim", "--spawn", "hover", "--truth", *links, *extra),
                                     stdout=self.log,
                                     stderr=subprocess.STDOUT, cwd=ROOT)  # fmt: skip

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        stop_process(self.proc)
        self.log.close()


@contextlib.contextmanager
def vehicle(ports: list[int], *extra: str, log_path: Path | None = None):
    v = VehicleProcess(ports, *extra, log_path=log_path)
    try:
        yield v
    finally:
        v.stop()


def fly(port: int, log_dir: Path, cache: Path, *extra: str, timeout_s: float = 180.0):
    """Run ``quadpayload fly`` to completion against the vehicle on ``port``."""
    return subprocess.run(
        cli("fly", "--connect", f"udpin:127.0.0.1:{port}", "--log", str(log_dir),
            "--gains-cache", str(cache), *extra),
        capture_output=True, text=True, timeout=timeout_s, cwd=ROOT,
    )  # fmt: skip


def start_fly(port: int, log_dir: Path, cache: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        cli("fly", "--connect", f"udpin:127.0.0.1:{port}", "--log", str(log_dir),
            "--gains-cache", str(cache), *extra),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )  # fmt: skip


_DUMP = (
    "import runpy, sys; "
    "from quadpayload.bridge.flight.connection import project_dialect; project_dialect(); "
    "sys.argv = ['mavlogdump.py', '--dialect', 'quadpayload'] + sys.argv[1:]; "
    f"runpy.run_path({str(MAVLOGDUMP)!r}, run_name='__main__')"
)


def mavlogdump(path: Path, *args: str) -> list[str]:
    """Lines printed by pymavlink's mavlogdump.py (with the project dialect registered)."""
    result = subprocess.run([sys.executable, "-c", _DUMP, *args, str(path)], capture_output=True,
                            text=True, timeout=120, check=True, cwd=ROOT)  # fmt: skip
    return [line for line in result.stdout.splitlines() if line.strip()]


register_with_mavutil()

CLIENT_SYSID = 255
#: Today's tests start in the air; tests/test_vehicle_ground.py starts landed.
HOVER = Spawn(kind="hover")
CLIENT_COMPID = 190


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client(url: str, **kwargs: Any) -> Any:
    """A pymavlink connection speaking the project dialect."""
    conn = mavutil.mavlink_connection(
        url,
        source_system=CLIENT_SYSID,
        source_component=CLIENT_COMPID,
        dialect="quadpayload",
        **kwargs,
    )
    conn.mav.robust_parsing = True
    with contextlib.suppress(AttributeError, OSError):
        conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    return conn


@contextlib.contextmanager
def running_vehicle(
    config: VehicleConfig | None = None, **changes: Any
) -> Iterator[tuple[VehicleRuntime, Any]]:
    """A vehicle in a thread sending to a fresh client socket; yields (vehicle, client)."""
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    cfg = replace(
        # The vehicle's own tests check exact kinematics and read PAYLOAD_STATE: ideal, truth.
        config or VehicleConfig(spawn=HOVER, realism="ideal", truth=True),
        links=(f"udpout:127.0.0.1:{port}",),
        **changes,
    )
    vehicle = VehicleRuntime(cfg)
    thread = threading.Thread(target=vehicle.run, name="vehicle", daemon=True)
    thread.start()
    try:
        assert recv(conn, "HEARTBEAT", 5.0) is not None, "no heartbeat from the vehicle"
        yield vehicle, conn
    finally:
        vehicle.stop()
        thread.join(5.0)
        conn.close()
        assert not thread.is_alive(), "vehicle thread did not stop"


def recv(
    conn: Any,
    mtype: str | tuple[str, ...],
    timeout_s: float,
    condition: Callable[[Any], bool] | None = None,
) -> Any:
    """The next message of ``mtype`` (and meeting ``condition``) within ``timeout_s``."""
    types = (mtype,) if isinstance(mtype, str) else mtype
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        m = conn.recv_match(type=list(types), blocking=True, timeout=min(left, 0.2))
        if m is not None and (condition is None or condition(m)):
            return m


def command(
    conn: Any, cmd: int, *params: float, target_component: int = 1, timeout_s: float = 3.0
) -> Any:
    """Send COMMAND_LONG and return its COMMAND_ACK."""
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, target_component, cmd, 0, *p)
    return recv(conn, "COMMAND_ACK", timeout_s, lambda m: m.command == cmd)


def send_motor(conn: Any, u: list[float]) -> None:
    conn.mav.set_actuator_control_target_send(
        int(time.monotonic() * 1e6), 0, 1, 1, list(u) + [0.0] * (8 - len(u))
    )


def stream_motors(conn: Any, u: list[float], duration_s: float, rate_hz: float = 50.0) -> float:
    """Send motor commands at ``rate_hz`` for ``duration_s``; return the wall time of the last."""
    period = 1.0 / rate_hz
    end = time.monotonic() + duration_s
    last = time.monotonic()
    while time.monotonic() < end:
        send_motor(conn, u)
        last = time.monotonic()
        drain(conn, last + period)
    return last


def stream_for_vehicle_time(
    conn: Any,
    vehicle: Any,
    duration_s: float,
    u: list[float] | None = None,
    send: Callable[[], None] | None = None,
    rate_hz: float = 50.0,
) -> None:
    """Send motor commands (``u``, or call ``send``) at ``rate_hz`` until ``duration_s`` of the
    vehicle's own time has passed: a starved vehicle thread runs its clock slower than the
    wall clock, so a wall-clock stream may be too short for it (OFFBOARD wants 1 s)."""
    send = send if send is not None else (lambda: send_motor(conn, u))
    start = vehicle.now_s
    deadline = time.monotonic() + 60.0 + duration_s  # bounds a vehicle that stopped
    while vehicle.now_s - start < duration_s:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the vehicle's clock stopped at {vehicle.now_s:.3f} s")
        send()
        drain(conn, time.monotonic() + 1.0 / rate_hz)


def drain(conn: Any, until: float) -> int:
    """Read and drop input until the monotonic time ``until`` (a client that stops reading
    lets its socket buffer overflow, and then loses the replies it waits for)."""
    n = 0
    while True:
        left = until - time.monotonic()
        if left <= 0:
            return n
        if conn.recv_match(blocking=True, timeout=min(left, 0.05)) is not None:
            n += 1


def set_mode(conn: Any, main: int, sub: int = 0) -> Any:
    return command(conn, qp.MAV_CMD_DO_SET_MODE, qp.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
