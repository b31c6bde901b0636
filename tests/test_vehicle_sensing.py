"""The vehicle measures, it does not tell: its telemetry against the truth, on its own clock.

A lockstep vehicle in this process, a pymavlink client on loopback. Each step's telemetry is
read up to its PAYLOAD_STATE (``truth=True`` here: the truth to compare with), so every
message is known to have left at the step's vehicle time ``k * PERIOD_S``.
"""

from __future__ import annotations

import math
import threading
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from quadpayload.firmware_params import Airframe
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from quadpayload.sim.vehicle.sensors.cable_encoder import CABLE_SENSOR_COMPONENT, direction_frd
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.vehicle_support import HOVER, client, command, free_udp_port

PERIOD_S = 0.004
AIRFRAME = Airframe.from_file()
CABLE_M = AIRFRAME.cable_length_m
#: The normalized hover command of the shipped airframe.
U_HOVER = AIRFRAME.hover_speed_rad_s / AIRFRAME.omega_max_rad_s
STEP_TYPES = ("PAYLOAD_STATE", "ATTITUDE", "ODOMETRY", "LOCAL_POSITION_NED", "CABLE_SENSOR",
              "ESC_STATUS", "HIGHRES_IMU", "COMMAND_ACK", "PARAM_VALUE")  # fmt: skip


@dataclass
class Flight:
    """What a lockstep run saw: per message type, (step vehicle time, message)."""

    seen: dict[str, list] = field(default_factory=lambda: defaultdict(list))

    def truth_at(self, time_usec: int):
        return self._truth[time_usec]

    def index_truth(self) -> None:
        self._truth = {m.time_usec: m for _, m in self.seen["PAYLOAD_STATE"]}


def _quad_ned(ps) -> np.ndarray:
    """The quad's true position (NED) from PAYLOAD_STATE: payload + L rho."""
    a, b = ps.alpha, ps.beta
    rho_ned = np.array([-math.sin(b), math.cos(a) * math.cos(b), -math.sin(a) * math.cos(b)])
    return np.array([ps.x, ps.y, ps.z]) + CABLE_M * rho_ned


def _fly(n_steps: int, tmp_path: Path | None = None, params: dict[str, float] | None = None,
         hook=None, **config) -> Flight:  # fmt: skip
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    cfg = VehicleConfig(links=(f"udpout:127.0.0.1:{port}",), lockstep=True,
                        lockstep_period_s=PERIOD_S, spawn=HOVER, truth=True, **config)  # fmt: skip
    vehicle = VehicleRuntime(cfg)
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    flight = Flight()
    u = [0.0] * 8
    try:
        for k in range(n_steps):
            while True:
                m = conn.recv_match(type=list(STEP_TYPES), blocking=True, timeout=5.0)
                assert m is not None, f"no telemetry at step {k}"
                flight.seen[m.get_type()].append((k * PERIOD_S, m))
                if m.get_type() == "PAYLOAD_STATE":
                    assert m.time_usec == round(k * PERIOD_S * 1e6)
                    break
            if k == 0:
                for name, value in (params or {}).items():
                    conn.mav.param_set_send(1, 1, name.encode(), value, qp.MAV_PARAM_TYPE_REAL32)
            if hook is not None:
                u = hook(k, conn, u) or u
            conn.mav.set_actuator_control_target_send(k + 1, 0, 1, 1, u)
    finally:
        vehicle.stop()
        thread.join(5.0)
        conn.close()
    flight.index_truth()
    return flight


def test_estimate_is_noisy_late_and_stamped_with_its_sample_time():
    f = _fly(500, realism="nominal", seed=1)  # 2 s hanging in HOLD
    lat, err = [], []
    for sent_s, m in f.seen["ODOMETRY"]:
        lat.append(sent_s - m.time_usec * 1e-6)
        truth = f.truth_at(m.time_usec)
        err.append(np.array([m.x, m.y, m.z]) - _quad_ned(truth))
        assert m.estimator_type == qp.MAV_ESTIMATOR_TYPE_AUTOPILOT
        assert m.frame_id == qp.MAV_FRAME_LOCAL_NED and m.child_frame_id == qp.MAV_FRAME_LOCAL_NED
        assert m.pose_covariance[0] == pytest.approx(0.01**2, rel=1e-3)
        assert math.isnan(m.pose_covariance[1])
    # SIM_EST_LAT 10 ms on a 4 ms lockstep step: first sent 10..14 ms after its sample.
    assert len(lat) > 50
    assert 0.010 - 1e-6 <= min(lat) and max(lat) < 0.010 + PERIOD_S + 1e-6
    err = np.array(err)
    # SIM_POS_NOISE 1 cm white (the 1.3 mm/sqrt(s) walk adds < 3 % over 2 s).
    assert np.std(err, axis=0) == pytest.approx([0.01] * 3, rel=0.3)
    # ATTITUDE is late too, by the same latency.
    att_lat = [s - m.time_boot_ms * 1e-3 for s, m in f.seen["ATTITUDE"]]
    assert 0.010 - 1e-3 <= min(att_lat) and max(att_lat) < 0.010 + PERIOD_S + 1e-3


def test_ideal_is_exact_and_immediate():
    f = _fly(50, realism="ideal")
    for sent_s, m in f.seen["ODOMETRY"]:
        assert sent_s == pytest.approx(m.time_usec * 1e-6)
        assert np.array([m.x, m.y, m.z]) == pytest.approx(
            _quad_ned(f.truth_at(m.time_usec)), abs=1e-6
        )


def test_a_seed_repeats_a_run_and_another_seed_does_not():
    def odometry(seed):
        return [
            bytes(m.get_payload())
            for _, m in _fly(60, realism="nominal", seed=seed).seen["ODOMETRY"]
        ]

    first = odometry(3)
    assert first == odometry(3)
    assert first != odometry(4)


def _rotation_ned_frd(att) -> np.ndarray:
    from quadpayload.sim.plant.kinematics import rotation as _rotation

    r = np.array(_rotation(att.roll, -att.pitch, -att.yaw)).reshape(3, 3)  # NWU <- FLU
    flip = np.diag([1.0, -1.0, -1.0])
    return flip @ r @ flip  # NED <- FRD


def test_encoder_rotated_by_the_reported_attitude_gives_the_cable_direction():
    offset = 0.03  # rad, on the x axis: must appear as a bias of that size

    def swing(k, conn, u):
        # Swing the payload: a short tilt from a differential command in OFFBOARD.
        if k == 260:
            conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        if 270 <= k < 300:  # PX4 motors 1 (right) and 2 (left): a roll
            return [U_HOVER + 0.04, U_HOVER - 0.04, U_HOVER, U_HOVER] + [0.0] * 4
        if k == 300:
            conn.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)  # back to HOLD
        return [U_HOVER] * 4 + [0.0] * 4

    f = _fly(600, realism="nominal", seed=2, params={"SIM_CBL_OFF_X": offset, "SIM_CBL_OFF_Y": 0.0},
             hook=swing)  # fmt: skip
    att = {round(m.time_boot_ms * 1000): m for _, m in f.seen["ATTITUDE"]}
    errs, bias_x, swings = [], [], []
    readings = [m for _, m in f.seen["CABLE_SENSOR"]]
    assert readings and all(m.get_srcComponent() == CABLE_SENSOR_COMPONENT for m in readings)
    for m in readings:
        assert m.counts_per_rev == 4096
        assert m.angle_x == pytest.approx(m.count_x * 2 * math.pi / 4096, abs=1e-6)
        a = att.get(m.time_usec)
        if a is None or m.time_usec < 20_000:  # the attitude sample of the same instant
            continue
        truth = f.truth_at(m.time_usec)
        rho_ned = np.array([-math.sin(truth.beta), math.cos(truth.alpha) * math.cos(truth.beta),
                            -math.sin(truth.alpha) * math.cos(truth.beta)])  # fmt: skip
        true_d = -rho_ned
        R = _rotation_ned_frd(a)
        d_world = R @ direction_frd(m.angle_x - offset, m.angle_y)
        errs.append(math.acos(min(1.0, float(d_world @ true_d))))
        # The offset as a bias: the raw x reading against the truth in the reported body frame.
        body = R.T @ true_d
        bias_x.append(m.angle_x - math.atan2(-body[1], body[2]))
        swings.append(math.acos(min(1.0, body[2])))
    # The cable moved well away from the body's z axis (the quad rolled, the payload swung).
    assert max(swings) > 0.1, f"the cable stayed near the body axis ({max(swings):.3f} rad)"
    # Encoder (1.5 mrad, 1.5 mrad counts) and attitude (5 mrad per angle) errors: ~1 cm per m.
    assert np.percentile(errs, 95) < 0.025
    assert np.mean(bias_x) == pytest.approx(offset, abs=0.004)


def test_rotor_speed_reaches_63_percent_at_the_time_constant():
    tau = 0.05
    params = {"SIM_MOT_TAU": tau, "SIM_ESC_NOISE": 0.0, "SIM_ESC_RATE": 0.0, "SIM_MOT_STEPS": 0.0}
    step_at = 300

    def step(k, conn, u):
        if k == 1:
            command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, qp.MAVLINK_MSG_ID_ESC_STATUS, 4000)
        if k == 260:
            conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        return [U_HOVER + (0.05 if k >= step_at else 0.0)] * 4 + [0.0] * 4

    f = _fly(step_at + 60, realism="nominal", params=params, hook=step)
    t0 = step_at * PERIOD_S  # the command of step 300 drives the physics from then on
    series = sorted((m.time_usec * 1e-6, m.rpm[0]) for _, m in f.seen["ESC_STATUS"])
    before = [r for t, r in series if t <= t0 + 1e-9][-1]
    after = series[-1][1]
    assert after > before
    frac = [(t - t0, (r - before) / (after - before)) for t, r in series if t > t0]
    t63 = next(t for t, x in frac if x >= 1 - math.exp(-1))
    prev = max(t for t, x in frac if t < t63)
    # The first 4 ms sample at or past 63 %: tau lies in (prev, t63].
    assert prev < tau <= t63 + 1e-9


def test_truth_is_apart(tmp_path):
    log = tmp_path / "vehicle.tlog"
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    vehicle = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{port}",), spawn=HOVER,
                                           tlog_path=log, duration_s=1.0))  # fmt: skip
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        assert conn.recv_match(type="ODOMETRY", blocking=True, timeout=5.0) is not None
        ack = command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, qp.MAVLINK_MSG_ID_PAYLOAD_STATE, 20000)
        assert ack.result == qp.MAV_RESULT_DENIED
        assert conn.recv_match(type="PAYLOAD_STATE", blocking=True, timeout=0.5) is None
    finally:
        thread.join(10.0)
        conn.close()
    logged = mavutil.mavlink_connection(str(log), dialect="quadpayload")
    kinds = set()
    while (m := logged.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"PAYLOAD_STATE", "ODOMETRY", "CABLE_SENSOR"} <= kinds


def test_mean_wind_pushes_the_payload_by_its_drag():
    """A steady 6 m/s wind on a 0.01 m^2 drag area: 0.22 N downwind, so the hanging payload
    settles with tension sqrt((m g)^2 + F^2) and the cable tilted by atan(F / (m g))."""
    wind, cda = 6.0, 0.01
    params = {"SIM_WIND_N": wind, "SIM_DRAG_PAY": cda}
    f = _fly(1500, realism="ideal", params=params)  # 6 s: the hold's integral creeps back slowly
    m, g = AIRFRAME.payload_mass_kg, AIRFRAME.gravity_m_s2
    drag = 0.5 * 1.225 * cda * wind**2
    last = [msg for _, msg in f.seen["PAYLOAD_STATE"]][-50:]
    assert max(abs(p.vx) + abs(p.vy) + abs(p.vz) for p in last) < 0.1, "not settled"
    tension = np.mean([p.tension for p in last])
    assert tension == pytest.approx(math.hypot(m * g, drag), rel=0.02)
    # rho (payload -> quad) leans upwind: its north component -sin(beta) < 0.
    tilt = np.mean([math.asin(math.sin(p.beta)) for p in last])
    assert tilt == pytest.approx(math.atan2(drag, m * g), abs=0.02)


def test_true_params_fly_another_airframe_than_the_one_served(tmp_path):
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, read_params, write_params

    pf = read_params(DEFAULT_PARAMS_PATH)
    heavy = tmp_path / "heavy.params"
    write_params(heavy, replace(pf, params=pf.params.replace(QP_MASS_PAY=0.08)))
    f = _fly(600, realism="ideal", true_params_path=heavy, params={"QP_MASS_PAY": 0.06})
    values = [m for _, m in f.seen["PARAM_VALUE"] if m.param_id == "QP_MASS_PAY"]
    assert values and values[-1].param_value == pytest.approx(0.06)  # what the autopilot knows
    last = [m for _, m in f.seen["PAYLOAD_STATE"]][-50:]
    # The cable carries the true payload: 0.08 kg, whatever the parameter says.
    assert np.mean([p.tension for p in last]) == pytest.approx(
        0.08 * AIRFRAME.gravity_m_s2, rel=0.02
    )


def test_broken_true_params_is_one_line_and_exit_2(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tQP_MASS_PAY\tnot-a-number\t9\n")
    res = subprocess.run([sys.executable, "-m", "quadpayload.bridge.cli", "sim", "--true-params",
                          str(bad), "--duration", "0.1", "--link", "udpout:127.0.0.1:9"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.params" in lines[0], res.stderr


def test_harsh_still_holds_and_reports_everything():
    f = _fly(500, realism="harsh", seed=5)  # 2 s in a breeze with light turbulence
    for kind in ("ODOMETRY", "ATTITUDE", "LOCAL_POSITION_NED", "HIGHRES_IMU", "CABLE_SENSOR"):
        assert f.seen[kind], kind
    assert {m.counts_per_rev for _, m in f.seen["CABLE_SENSOR"]} == {1024}  # 10 bits
    last = [m for _, m in f.seen["PAYLOAD_STATE"]][-1]
    assert abs(last.x) < 0.5 and abs(last.y) < 0.5 and last.tension > 0
    # Decimetre-grade position: the estimate strays from the truth by more than nominal's cm.
    err = [np.linalg.norm(np.array([m.x, m.y, m.z]) - _quad_ned(f.truth_at(m.time_usec)))
           for _, m in f.seen["ODOMETRY"]]  # fmt: skip
    assert 0.1 < np.mean(err) < 1.5
