"""Link faults: motor commands applied in time_usec order whatever the network does, and the
mixed design's step test flown through the fault proxy.

The full loss (0-50 %) and jitter (0-50 ms) curve is benchmarks/reliability.py's; the default
run checks ordering on the vehicle, the slow run flies one step at 10 % loss and 10 ms jitter.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from quadpayload.bridge.tools.proxy import FaultProxy, FaultSpec
from tests.bridge_harness import fly, free_udp_port, vehicle
from tests.vehicle_support import drain, running_vehicle

STEP = np.array([-1.0, 1.0, 1.0])
STEP_TOLERANCE_M = 0.05


def _motor(conn, t_us: int, u: float) -> None:
    conn.mav.set_actuator_control_target_send(t_us, 0, 1, 1, [u] * 4 + [0.0] * 4)


def test_an_older_motor_command_arriving_late_is_not_applied():
    with running_vehicle() as (v, conn):
        now_us = int(time.monotonic() * 1e6)
        _motor(conn, now_us, 0.71)
        drain(conn, time.monotonic() + 0.1)
        _motor(conn, now_us - 20_000, 0.72)  # reordered: 20 ms older, arrives after
        drain(conn, time.monotonic() + 0.1)
        assert np.allclose(v.fc.last_valid_u, 0.71)


def test_a_duplicated_motor_command_is_applied_once():
    with running_vehicle() as (v, conn):
        now_us = int(time.monotonic() * 1e6)
        _motor(conn, now_us, 0.7)
        drain(conn, time.monotonic() + 0.1)
        first = v.fc.last_valid_s
        time.sleep(0.05)
        _motor(conn, now_us, 0.7)  # the same packet again, 50 ms later
        drain(conn, time.monotonic() + 0.1)
        assert v.fc.last_valid_s == first


@dataclass(frozen=True)
class FlightResult:
    loss: float
    jitter_s: float
    returncode: int
    end_error_m: float
    max_error_after_settle_m: float
    reason: str
    stderr_tail: str


def fly_through_proxy(tmp_path: Path, cache: Path, spec: FaultSpec) -> FlightResult:
    """The mixed design's step (real time, 250 Hz) with the proxy between vehicle and bridge."""
    import json

    from quadpayload.bridge.flight.internals_log import read_internals

    bridge_port = free_udp_port()
    log_dir = tmp_path / f"loss{spec.loss:g}_jitter{spec.jitter_s * 1e3:g}"
    with FaultProxy(("127.0.0.1", 0), ("127.0.0.1", bridge_port), spec, duration_s=300) as p:
        with vehicle([p.listen_address[1]], log_path=tmp_path / "sim.log"):
            res = fly(bridge_port, log_dir, cache, "--design", "mixed", "--no-resynthesis",
                      timeout_s=240)  # fmt: skip
    end_err, settle_err, reason = float("nan"), float("nan"), "no log"
    try:
        d = read_internals(log_dir / "internals.csv")
        pos = d["x"][:, [0, 2, 4]]
        target = pos[0] + STEP
        err = np.linalg.norm(pos - target, axis=1)
        end_err = float(err[-1])
        late = d["t_s"] >= d["t_s"][0] + 8.0  # the paper's step settles within ~5 s
        settle_err = float(err[late].max()) if late.any() else float("nan")
        reason = json.loads((log_dir / "outcome.json").read_text())["reason"]
    except Exception as exc:  # noqa: BLE001 - reported in the table, not raised
        reason = f"{reason}: {exc}"
    return FlightResult(spec.loss, spec.jitter_s, res.returncode, end_err, settle_err, reason,
                        res.stderr[-300:])  # fmt: skip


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
