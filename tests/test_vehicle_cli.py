"""``quadpayload sim`` as a user runs it: a subprocess, real files, real sockets."""

from __future__ import annotations

import json
import subprocess
import sys

from pymavlink import mavutil

from tests.vehicle_support import client, free_udp_port, recv


def _sim(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "quadpayload.bridge.cli", "sim", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_a_broken_params_file_is_one_line_naming_the_line(tmp_path):
    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tQP_MASS_PAY\tabc\t9\n")
    res = _sim("--params", str(bad), "--duration", "0.1")
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.params:1" in lines[0]


def test_a_bad_link_url_says_what_is_expected():
    res = _sim("--link", "udpout:nowhere", "--duration", "0.1")
    assert res.returncode == 2
    assert "udpout:HOST:PORT" in res.stderr


def test_runs_for_a_duration_logs_a_tlog_and_writes_stats(tmp_path):
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    tlog = tmp_path / "flight.tlog"
    stats = tmp_path / "stats.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "quadpayload.bridge.cli",
            "sim",
            "--link",
            f"udpout:127.0.0.1:{port}",
            "--duration",
            "3",
            "--log",
            str(tlog),
            "--stats-json",
            str(stats),
        ],
    )
    try:
        assert recv(conn, "HEARTBEAT", 30.0) is not None
        conn.mav.param_request_read_send(1, 1, b"QP_MASS_PAY", -1)
        assert recv(conn, "PARAM_VALUE", 5.0) is not None
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        conn.close()
    data = json.loads(stats.read_text())
    assert data["vehicle_time_s"] >= 3.0
    assert data["ticks"]["ticks"] >= 3000
    log = mavutil.mavlink_connection(str(tlog), dialect="quadpayload")
    types = set()
    stamps = []
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
        stamps.append(m._timestamp)
    assert {"HEARTBEAT", "ATTITUDE", "PAYLOAD_STATE", "PARAM_REQUEST_READ", "PARAM_VALUE"} <= types
    assert stamps == sorted(stamps)


class TestCpuPinning:
    def test_cpu_lists_read_as_taskset_writes_them(self):
        from quadpayload.bridge.commands.cpu import parse_cpu_list

        assert parse_cpu_list("1") == (1,)
        assert parse_cpu_list("0,2-3") == (0, 2, 3)
        assert parse_cpu_list(" 3 , 1-2,1") == (1, 2, 3)

    def test_bad_cpu_lists_are_refused_with_the_item(self):
        import pytest

        from quadpayload.bridge.commands.cpu import parse_cpu_list
        from quadpayload.firmware_params import QuadPayloadError

        for text, item in (("x", "'x'"), ("3-1", "'3-1'"), ("", "''"), ("1,-2", "'-2'")):
            with pytest.raises(QuadPayloadError, match=item):
                parse_cpu_list(text)

    def test_a_cpu_this_process_may_not_use_is_one_clear_line(self):
        import os

        absent = max(os.sched_getaffinity(0)) + 1
        res = _sim("--cpu", str(absent), "--duration", "0.1")
        assert res.returncode == 2
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and f"CPU {absent} is not available" in lines[0]

    def test_the_vehicle_runs_pinned_to_the_cpu_given(self):
        import os
        import time

        cpu = max(os.sched_getaffinity(0))
        proc = subprocess.Popen(
            [sys.executable, "-m", "quadpayload.bridge.cli", "sim", "--cpu", str(cpu),
             "--duration", "30",
             "--link", f"udpout:127.0.0.1:{free_udp_port()}"],
            stderr=subprocess.PIPE,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 30.0
            seen = os.sched_getaffinity(proc.pid)
            while seen != {cpu} and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.05)
                seen = os.sched_getaffinity(proc.pid)
            assert seen == {cpu}
        finally:
            proc.kill()
            proc.wait(10)
