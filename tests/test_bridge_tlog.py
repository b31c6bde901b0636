"""The .tlog writer: format readable by pymavlink and mavlogdump.py, both directions, crash-safe."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from quadpayload.sim.wire.tlog import TlogError, TlogWriter

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def _read_tlog(path):
    """(timestamp_s, message) of every record, read by pymavlink's own log reader."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        msg = log.recv_match()
        if msg is None:
            return out
        out.append((msg._timestamp, msg))


def _mavlogdump(path, *args):
    result = subprocess.run(
        [sys.executable, str(MAVLOGDUMP), "--dialect", "common", *args, str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return [line for line in result.stdout.splitlines() if line.strip()]


def test_records_are_timestamped_raw_packets(tmp_path):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    times = iter([1_700_000_000.25, 1_700_000_000.5])
    with TlogWriter(tmp_path / "a.tlog", clock=lambda: next(times)) as w:
        raw = [
            mavlink2.MAVLink_attitude_message(i, 0.1 * i, 0, 0, 0, 0, 0).pack(mav) for i in range(2)
        ]
        for r in raw:
            w.write_packet(r)
    data = (tmp_path / "a.tlog").read_bytes()
    assert data == (
        int(1_700_000_000.25e6).to_bytes(8, "big")
        + raw[0]
        + int(1_700_000_000.5e6).to_bytes(8, "big")
        + raw[1]
    )
    records = _read_tlog(tmp_path / "a.tlog")
    assert [m.time_boot_ms for _, m in records] == [0, 1]
    assert records[1][0] == pytest.approx(1_700_000_000.5)


def test_unwritable_path_is_a_clear_error(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(TlogError, match="cannot create telemetry log"):
        TlogWriter(tmp_path / "file" / "x.tlog")


def test_logs_both_directions_of_a_real_udp_link(tmp_path):
    bridge = mavutil.mavlink_connection(
        "udpin:127.0.0.1:0", source_system=255, source_component=190, dialect="common"
    )
    port = bridge.port.getsockname()[1]
    vehicle = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common"
    )
    writer = TlogWriter(tmp_path / "link.tlog")
    writer.attach(bridge)
    try:
        vehicle.mav.heartbeat_send(2, 12, 0, 0, 3)
        hb = bridge.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None
        bridge.mav.set_actuator_control_target_send(123, 0, 1, 1, [0.7] * 4 + [0] * 4)
        got = vehicle.recv_match(type="SET_ACTUATOR_CONTROL_TARGET", blocking=True, timeout=5)
        assert got is not None
    finally:
        writer.close()
        bridge.close()
        vehicle.close()
    records = _read_tlog(tmp_path / "link.tlog")
    kinds = [(m.get_type(), m.get_srcSystem()) for _, m in records]
    assert kinds == [("HEARTBEAT", 1), ("SET_ACTUATOR_CONTROL_TARGET", 255)]
    assert list(records[1][1].controls[:4]) == pytest.approx([0.7] * 4)
    lines = _mavlogdump(tmp_path / "link.tlog")
    assert len(lines) == 2 and "SET_ACTUATOR_CONTROL_TARGET" in lines[1]


_WRITER = textwrap.dedent(
    """
    import sys, time
    from pymavlink.dialects.v20 import common
    from quadpayload.sim.wire.tlog import TlogWriter
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    w = TlogWriter(sys.argv[1])
    print("ready", flush=True)
    i = 0
    deadline = time.monotonic() + 20.0  # bounded even if the parent forgets to kill it
    while time.monotonic() < deadline:
        w.write_packet(common.MAVLink_attitude_message(i, 0, 0, 0, 0, 0, 0).pack(mav))
        print(i, flush=True)  # reported written: the parent checks each reported one is kept
        i += 1
        time.sleep(0.0005)
    """
)


@pytest.mark.parametrize(
    "seed", [1, *(pytest.param(s, marks=pytest.mark.slow) for s in (2, 3, 4, 5))]
)
def test_sigkill_loses_no_record_the_writer_reported_written(tmp_path, seed):
    path = tmp_path / "killed.tlog"
    child = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert child.stdout.readline().strip() == "ready"
        # kill after a random number of records (counted, not timed: load slows the writer)
        target = random.Random(seed).randint(200, 1600)
        while int(child.stdout.readline()) < target:
            pass
        t_kill = time.time()
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    # the pipe keeps every line printed before the kill; a torn last line is not a report
    printed = child.stdout.read().split("\n")[:-1]
    last_reported = int(printed[-1]) if printed else target
    records = _read_tlog(path)
    assert len(records) > target
    # no record lost or torn: the counter runs without a gap and the file ends on a record
    assert [m.time_boot_ms for _, m in records] == list(range(len(records)))
    # nothing the writer reported written is lost (judged by the writer's own count, not by
    # wall time, which a loaded machine stretches); at most the one record after the report
    assert last_reported + 1 <= len(records) <= last_reported + 2
    assert records[-1][0] <= t_kill
    lines = _mavlogdump(path, "--types", "ATTITUDE")
    assert len(lines) == len(records)
