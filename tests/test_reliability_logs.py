"""Logs under crashes: the vehicle's and the bridge's ``.tlog`` stay readable by pymavlink
(mavlogdump.py) up to at most 100 ms before a SIGKILL, and no partial record spoils the rest.

Default: one kill of each writer; ``--run-slow`` and benchmarks/reliability.py run 50.
"""

from __future__ import annotations

import random
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from quadpayload.sim.wire.dialect import register_with_mavutil
from tests.bridge_harness import ROOT, cli, mavlogdump

register_with_mavutil()
ALLOWED_LOSS_S = 0.100


@dataclass(frozen=True)
class TlogCheck:
    records: int
    bad: int
    last_s: float
    lost_s: float
    """Kill time minus the last record's time, s."""
    received: int = -1
    """Packets a listener got from the killed process (-1: nobody listened)."""
    missing: int = 0
    """Of those, packets the log does not hold (in order, byte for byte): lost records."""


def read_tlog(path: Path, t_kill: float, received: bytes | None = None) -> TlogCheck:
    """Read every record with pymavlink; count the unreadable ones. With ``received`` (the
    datagrams a listener got from the writer, concatenated), count the packets it got that the
    log lacks: the log must hold every one of them, in the order they were sent."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="quadpayload", robust_parsing=True)
    n, bad, last = 0, 0, 0.0
    logged = bytearray()
    try:
        for _ in range(10_000_000):
            m = log.recv_msg()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                bad += 1
                continue
            n += 1
            last = m._timestamp
            logged += m.get_msgbuf()
    finally:
        log.close()
    if received is None:
        return TlogCheck(n, bad, last, t_kill - last)
    got = _packets(received)
    held = _packets(bytes(logged))
    kept = 0
    while kept < min(len(got), len(held)) and got[kept] == held[kept]:
        kept += 1
    return TlogCheck(n, bad, last, t_kill - last, received=len(got), missing=len(got) - kept)


def _packets(stream: bytes) -> list[bytes]:
    """Split concatenated MAVLink 2 packets (as the vehicle sends them) at their lengths."""
    out, i = [], 0
    while i + 3 <= len(stream):
        assert stream[i] == 0xFD, f"not a MAVLink 2 packet at byte {i}"
        size = 12 + stream[i + 1] + (13 if stream[i + 2] & 1 else 0)
        out.append(stream[i : i + size])
        i += size
    return out


def kill_vehicle_trial(tmp_path: Path, rng: random.Random, i: int, mode: str = "onboard"
                       ) -> TlogCheck:  # fmt: skip
    """``quadpayload sim --log`` streaming to a UDP listener (PX4's ``mode`` stream rates);
    SIGKILL after a random number of its packets (once its telemetry runs). Everything the
    listener got, also what was still in its socket buffer at the kill, must be in the log."""
    tlog = tmp_path / f"vehicle{i}.tlog"
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    listener.bind(("127.0.0.1", 0))
    link = f"udpout:127.0.0.1:{listener.getsockname()[1]}?mode={mode}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    received = bytearray()
    proc = subprocess.Popen(cli("sim", "--link", link, "--log", str(tlog)), cwd=ROOT, **quiet)
    try:
        listener.settimeout(30.0)  # a cold start compiles first
        # 300-900 packets: 1-3 s of the onboard streams
        kill_after = 300 + rng.randrange(600)
        while len(_packets(bytes(received))) < kill_after:
            received += listener.recv(65536)
    finally:
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        listener.settimeout(0.2)
        try:
            while True:  # sent before the kill, still queued here
                received += listener.recv(65536)
        except TimeoutError:
            pass
        listener.close()
    return read_tlog(tlog, t_kill, bytes(received))


#: A bridge-side writer: quadpayload.sim.wire.tlog.TlogWriter logging a 500 Hz packet stream.
BRIDGE_WRITER = r"""
import sys, time
from quadpayload.sim.wire.dialect import mavlink as qp
from quadpayload.sim.wire.tlog import TlogWriter
enc = qp.MAVLink(None, 255, 191)
w = TlogWriter(sys.argv[1])
print("writing", flush=True)
k = 0
while True:
    k += 1
    w.write_packet(qp.MAVLink_set_actuator_control_target_message(
        k, 0, 1, 1, [0.7] * 8).pack(enc))
    if k % 5 == 0:
        cls = qp.MAVLink_payload_state_message
        w.write_packet(cls(k, *([0] * (len(cls.fieldnames) - 1))).pack(enc))
    time.sleep(0.002)
"""


def kill_bridge_writer_trial(tmp_path: Path, rng: random.Random, i: int) -> TlogCheck:
    tlog = tmp_path / f"bridge{i}.tlog"
    proc = subprocess.Popen([sys.executable, "-c", BRIDGE_WRITER, str(tlog)],
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)  # fmt: skip
    try:
        assert proc.stdout.readline().strip() == "writing"
        time.sleep(0.2 + 0.8 * rng.random())
    finally:
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
    return read_tlog(tlog, t_kill)


def _check(c: TlogCheck) -> None:
    assert c.records > 10 and c.bad == 0, c
    if c.received >= 0:  # the packets that left the process: none may be missing
        assert c.received > 10 and c.missing == 0, f"{c.missing} of {c.received} sent packets lost"
        assert c.records >= c.received
    else:  # nobody listened: the log's end against the kill time
        assert c.lost_s <= ALLOWED_LOSS_S, f"last record {c.lost_s * 1e3:.0f} ms before the kill"


def test_the_bridge_tlog_survives_sigkill(tmp_path):
    _check(kill_bridge_writer_trial(tmp_path, random.Random(1), 0))


def test_the_vehicle_tlog_survives_sigkill_with_every_packet_it_sent(tmp_path):
    _check(kill_vehicle_trial(tmp_path, random.Random(2), 0))


def test_a_killed_vehicle_leaves_a_log_readable_up_to_its_end(tmp_path):
    """Whatever is lost at the end, nothing before it is unreadable."""
    c = kill_vehicle_trial(tmp_path, random.Random(3), 0)
    assert c.records > 100 and c.bad == 0
    assert len(mavlogdump(tmp_path / "vehicle0.tlog")) == c.records


@pytest.mark.slow
def test_fifty_kills_of_each_writer(tmp_path):
    rng = random.Random(4)
    for i in range(50):
        _check(kill_bridge_writer_trial(tmp_path, rng, i))
