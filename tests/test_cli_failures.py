"""Failures met by a running command, each one line on stderr and exit 2, never a traceback:
a telemetry log that cannot be written (the vehicle's and the bridge's), a CAN bus that cannot
be opened. Real processes, real sockets, a real full device (/dev/full)."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest

from tests.bridge_harness import cli, free_udp_port, vehicle
from tests.vehicle_support import client

FULL = Path("/dev/full")

needs_dev_full = pytest.mark.skipif(not FULL.exists(), reason="no /dev/full on this system")


def _one_error_line(stderr: str, prog: str) -> str:
    assert "Traceback" not in stderr, stderr
    errors = [line for line in stderr.splitlines() if "error" in line]
    assert len(errors) == 1, stderr
    assert errors[0].startswith(f"quadpayload {prog}: error: ")
    return errors[0]


@needs_dev_full
def test_the_vehicle_stops_with_one_line_when_its_tlog_cannot_be_written():
    port = free_udp_port()
    # the vehicle writes its first packet (a heartbeat) at once: the device is full
    res = subprocess.run(cli("sim", "--log", str(FULL), "--link", f"udpout:127.0.0.1:{port}",
                             "--duration", "30"),
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 2
    line = _one_error_line(res.stderr, "sim")
    assert f"cannot write telemetry log {FULL}" in line and "No space left" in line


@needs_dev_full
def test_the_bridge_stops_with_one_line_when_its_tlog_cannot_be_written(tmp_path):
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    os.symlink(FULL, log_dir / "flight.tlog")  # the bridge's tlog lands on a full device
    port = free_udp_port()
    bridge = subprocess.Popen(cli("fly", "--connect", f"udpin:127.0.0.1:{port}", "--log",
                                  str(log_dir), "--heartbeat-timeout", "60"),
                              stderr=subprocess.PIPE, text=True)  # fmt: skip
    # a stand-in autopilot: its heartbeat is the first packet the bridge logs
    gcs = client(f"udpout:127.0.0.1:{port}")
    try:
        deadline = time.monotonic() + 90.0  # bounds a broken run; no speed goal
        while bridge.poll() is None and time.monotonic() < deadline:
            gcs.mav.heartbeat_send(2, 12, 0, 0, 3)  # quadrotor, PX4, standby
            time.sleep(0.1)  # heartbeat pace, not a readiness wait
        err = bridge.communicate(timeout=10)[1]
    finally:
        gcs.close()
        if bridge.poll() is None:
            bridge.kill()
            bridge.communicate(timeout=10)
    assert bridge.returncode == 2
    line = _one_error_line(err, "fly")
    assert "cannot write telemetry log" in line and "flight.tlog" in line
    assert "No space left" in line


@pytest.mark.slow  # ~8-15 s: fly connects and loads its gains before it opens the bus
def test_fly_with_a_can_channel_it_cannot_open_is_one_line(tmp_path):
    port = free_udp_port()
    with vehicle([port], "--realism", "ideal", log_path=tmp_path / "sim.log"):
        res = subprocess.run(cli("fly", "--connect", f"udpin:127.0.0.1:{port}", "--output", "can",
                                 "--can-interface", "qp_udp", "--can-channel", "notaport",
                                 "--state-source", "truth", "--no-resynthesis"),
                             capture_output=True, text=True, timeout=180)  # fmt: skip
    assert res.returncode == 2
    line = _one_error_line(res.stderr, "fly")
    assert "cannot open CAN interface 'qp_udp' channel 'notaport'" in line
    assert "not a UDP port" in line
    # it failed before flying: no motor command, so nothing to hand back
    assert "engaged" not in res.stderr
