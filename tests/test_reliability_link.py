"""Link faults: motor commands applied in time_usec order whatever the network does, and the
mixed design's step test flown through the fault proxy.

The full loss (0-50 %) and jitter (0-50 ms) curve is benchmarks/reliability.py's; the default
run checks ordering on the vehicle, the slow run flies one step at 10 % loss and 10 ms jitter.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from benchmarks.trials_faults import (
    STEP_TOLERANCE_M,
    fly_through_proxy,
)
from quadpayload.bridge.tools.proxy import FaultSpec
from tests.vehicle_support import drain, running_vehicle


def _motor(conn, t_us: int, u: float) -> None:
    conn.mav.set_actuator_control_target_send(t_us, 0, 1, 1, [u] * 4 + [0.0] * 4)


def _took(v, u: float) -> bool:
    return v.fc.last_valid_u is not None and np.allclose(v.fc.last_valid_u, u)


def _until(conn, done, what: str) -> None:
    """Read the link until ``done()`` holds (the vehicle handled what was sent); the deadline
    only bounds a broken run, it is no speed goal."""
    deadline = time.monotonic() + 10.0
    while not done():
        assert time.monotonic() < deadline, f"the vehicle never {what}"
        drain(conn, time.monotonic() + 0.01)


def test_an_older_motor_command_arriving_late_is_not_applied():
    with running_vehicle() as (v, conn):
        now_us = int(time.monotonic() * 1e6)
        _motor(conn, now_us, 0.71)
        _until(conn, lambda: _took(v, 0.71), "took the first command")
        stale = v.fc.stale_motor_commands
        _motor(conn, now_us - 20_000, 0.72)  # reordered: 20 ms older, arrives after
        _until(conn, lambda: v.fc.stale_motor_commands == stale + 1, "judged the late one")
        assert np.allclose(v.fc.last_valid_u, 0.71)


def test_a_duplicated_motor_command_is_applied_once():
    with running_vehicle() as (v, conn):
        now_us = int(time.monotonic() * 1e6)
        _motor(conn, now_us, 0.7)
        _until(conn, lambda: _took(v, 0.7), "took the command")
        first, stale = v.fc.last_valid_s, v.fc.stale_motor_commands
        # 50 ms later on the vehicle's clock, so that applying it again would show
        _until(conn, lambda: v.now_s >= first + 0.05, "ran 50 ms on")
        _motor(conn, now_us, 0.7)  # the same packet again
        _until(conn, lambda: v.fc.stale_motor_commands == stale + 1, "judged the duplicate")
        assert v.fc.last_valid_s == first


@pytest.fixture(scope="module")
def gains_cache(tmp_path_factory, airframe):
    from quadpayload.bridge.flight.gains_cache import GainsCache

    d = tmp_path_factory.mktemp("gains")
    GainsCache(d).get("mixed", airframe)
    return d


def test_an_older_payload_state_arriving_late_does_not_replace_the_newer_one():
    from quadpayload.bridge.flight.telemetry import TelemetryState
    from quadpayload.sim.wire.dialect import mavlink as qp

    cls = qp.MAVLink_payload_state_message
    enc, dec = qp.MAVLink(None, 1, 1), qp.MAVLink(None, 255, 190)

    def payload(t_us: int):
        values = [t_us] + [0.0] * (len(cls.fieldnames) - 1)
        values[cls.fieldnames.index("alpha")] = np.pi / 2
        values[cls.fieldnames.index("taut")] = 1
        return dec.parse_buffer(bytes(cls(*values).pack(enc)))[0]

    tel = TelemetryState(max_age_s=1.0)
    assert tel.update(payload(8000), 0.0)
    assert not tel.update(payload(4000), 0.001)  # reordered: older, arrives later
    assert tel.samples["PAYLOAD_STATE"].message.time_usec == 8000


@pytest.mark.slow
def test_the_step_completes_within_5_cm_at_20_percent_loss(tmp_path, gains_cache):
    r = fly_through_proxy(tmp_path, gains_cache, FaultSpec(loss=0.2, seed=1))
    assert r.returncode == 0 and r.reason == "mission complete", r
    assert r.end_error_m < STEP_TOLERANCE_M, r


@pytest.mark.slow
def test_the_step_completes_within_5_cm_at_10_ms_jitter(tmp_path, gains_cache):
    r = fly_through_proxy(tmp_path, gains_cache, FaultSpec(jitter_s=0.01, seed=1))
    assert r.returncode == 0 and r.reason == "mission complete", r
    assert r.end_error_m < STEP_TOLERANCE_M, r
