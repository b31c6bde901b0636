"""Helpers for the bridge's two-process tests: a simulated vehicle process and the bridge CLI.

Every wait is bounded; ports are chosen at run time on 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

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
    "import runpy, sys; from quadpayload.bridge.flight.connection import project_dialect; project_dialect(); "
    "sys.argv = ['mavlogdump.py', '--dialect', 'quadpayload'] + sys.argv[1:]; "
    f"runpy.run_path({str(MAVLOGDUMP)!r}, run_name='__main__')"
)


def mavlogdump(path: Path, *args: str) -> list[str]:
    """Lines printed by pymavlink's mavlogdump.py (with the project dialect registered)."""
    result = subprocess.run([sys.executable, "-c", _DUMP, *args, str(path)], capture_output=True,
                            text=True, timeout=120, check=True, cwd=ROOT)  # fmt: skip
    return [line for line in result.stdout.splitlines() if line.strip()]
