"""PX4's rate loop in the simulated vehicle: SET_ATTITUDE_TARGET in OFFBOARD, rate steps.

A lockstep vehicle (real UDP on loopback, vehicle clock) gets body-rate setpoints; ATTITUDE
must show the right-signed rate within PX4's typical rise time, and the response must match
an independent linear model of the same PID + allocator + rotor lag, sampled as the vehicle
samples its gyro, within 5 % of the step.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from quadpayload.bridge.control.rate_plant import px4_normalized_mix, thrust_curve_slope
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, RateLoopParams, read_params
from quadpayload.sim.vehicle.allocation import Allocator, thrust_curve
from quadpayload.sim.vehicle.rate_control import (
    ATTITUDE_IGNORE,
    THROTTLE_IGNORE,
    YAW_RATE_IGNORE,
    RateController,
    RateSetpointError,
    rates_setpoint,
)
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from tests.vehicle_support import HOVER, client, free_udp_port, recv

PERIOD_S = 0.004
STEP_RAD_S = 0.5
#: The rotor lag the physics gets in the rate-step tests (the nominal realism's), s.
ROTOR_LAG_S = 0.03
#: PX4's typical 10-90 % rise times of a rate step with its default gains on a small quad:
#: tens of ms on roll and pitch, a few hundred on yaw (MC_YAWRATE_P 0.2 and the 2 Hz yaw
#: torque filter), s.
RISE_LIMIT_S = (0.1, 0.1, 0.6)


def _params() -> dict[str, float]:
    return dict(read_params(DEFAULT_PARAMS_PATH).params.items())


# ----------------------------------------------------------------------------- pure parts
def test_vehicle_allocator_and_the_companions_model_of_it_agree(airframe):
    ours = Allocator(airframe, 1.0)
    mix, scale = px4_normalized_mix(airframe)
    np.testing.assert_allclose(ours.mix, mix, atol=1e-12)
    np.testing.assert_allclose(ours.scale, scale, rtol=1e-12)
    # A unit normalized roll torque drives the left and right rotors by -1 and +1 (quad +).
    a = ours.allocate([0.1, 0.0, 0.0, 0.0, 0.0, -0.5]).actuators
    assert a[0] < 0.5 < a[1] and a[2] == pytest.approx(0.5) == a[3]


def test_airmode_off_lowers_thrust_to_keep_torque_but_never_raises_it(airframe):
    al = Allocator(airframe, 0.0)
    high = al.allocate([0.3, 0.0, 0.0, 0.0, 0.0, -0.9])
    assert high.actuators.max() <= 1.0 + 1e-12
    # Roll kept (right - left = 2 * 0.3), thrust given up instead.
    assert high.actuators[1] - high.actuators[0] == pytest.approx(0.6)
    assert high.actuators.mean() < 0.9
    low = al.allocate([0.3, 0.0, 0.0, 0.0, 0.0, -0.1])
    # Near zero thrust the roll torque is clipped, the thrust is not raised to keep it.
    assert low.actuators.min() == 0.0
    assert low.actuators.mean() <= 0.1 + 1e-12
    assert low.saturated_positive[0] and not low.saturated_negative[0]


@pytest.mark.parametrize("factor", [0.0, 0.3, 1.0])
def test_thrust_curve_inverts_px4s_thrust_model(factor):
    u = np.linspace(0.0, 1.0, 11)
    t = factor * u**2 + (1 - factor) * u
    np.testing.assert_allclose(thrust_curve(t, factor), u, atol=1e-12)


def test_integrator_clamps_and_stops_winding_into_saturation():
    c = RateController(RateLoopParams())
    for _ in range(2000):
        c.update(np.zeros(3), np.array([2.0, 0.0, 0.0]), np.zeros(3), 0.0025)
    assert c.integral[0] == pytest.approx(0.3)  # MC_RR_INT_LIM
    c.reset()
    c.set_saturation(np.array([True, False, False]), np.zeros(3, dtype=bool))
    c.update(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0025)
    assert c.integral[0] == 0.0
    c.update(np.zeros(3), np.array([-1.0, 0.0, 0.0]), np.zeros(3), 0.0025)
    assert c.integral[0] < 0.0  # unwinding is allowed


def test_set_attitude_target_read_as_px4_reads_it():
    sp = rates_setpoint(ATTITUDE_IGNORE, (0.1, -0.2, 0.3), 0.4)
    assert sp.rates_frd_rad_s == (0.1, -0.2, 0.3) and sp.thrust == 0.4
    sp = rates_setpoint(ATTITUDE_IGNORE | YAW_RATE_IGNORE, (0.1, 0.2, math.nan), 0.4)
    assert math.isnan(sp.rates_frd_rad_s[2])  # hold the current yaw rate
    # THRUST_BODY_SET (32) is PX4's for attitude setpoints: with rates the thrust field counts.
    assert rates_setpoint(ATTITUDE_IGNORE | 32, (0.0, 0.0, 0.0), 0.3).thrust == 0.3
    for mask, rates, thrust, why in (
        (0, (0, 0, 0), 0.5, "Attitude setpoint"),
        (ATTITUDE_IGNORE | THROTTLE_IGNORE, (0, 0, 0), 0.5, "thrust ignored"),
        (ATTITUDE_IGNORE, (math.nan, 0, 0), 0.5, "non-finite"),
        (ATTITUDE_IGNORE, (0, 0, 0), 1.2, r"outside \[0,1\]"),
        (ATTITUDE_IGNORE, (0, 0, 0), math.inf, r"outside \[0,1\]"),
    ):
        with pytest.raises(RateSetpointError, match=why):
            rates_setpoint(mask, rates, thrust)


# ------------------------------------------------------------------- offboard rules (no I/O)
@pytest.fixture()
def fc(plant, airframe):
    from quadpayload.sim.plant.model import hover
    from quadpayload.sim.vehicle.flight_controller import Spawn
    from quadpayload.sim.vehicle.hold import design_hold_gain
    from quadpayload.sim.vehicle.offboard_rates import RatesFlightController

    x = hover(plant, (0, 0, 2)).x0
    params = read_params(DEFAULT_PARAMS_PATH).params
    return RatesFlightController(design_hold_gain(plant), airframe.omega_max_rad_s,
                            airframe.model_order, params, x, Spawn(kind="hover")), x  # fmt: skip


def test_rate_setpoints_are_an_offboard_signal_with_px4s_entry_and_loss_rules(fc):
    from quadpayload.sim.vehicle.flight_controller import Mode

    fc, x = fc
    t = 0.0
    for _ in range(25):  # 0.5 s at 50 Hz: not yet enough for OFFBOARD (PX4: > 2 Hz for 1 s)
        assert not fc.rate_setpoint(ATTITUDE_IGNORE, (0.0, 0.0, 0.0), 0.49, t)
        t += 0.02
    assert fc.set_mode(Mode.OFFBOARD, x, t) != 0  # refused
    for _ in range(30):
        fc.rate_setpoint(ATTITUDE_IGNORE, (0.0, 0.0, 0.0), 0.49, t)
        t += 0.02
    assert fc.set_mode(Mode.OFFBOARD, x, t) == 0 and fc.rates_active
    assert fc.rate_setpoint(ATTITUDE_IGNORE, (0.1, 0.0, 0.0), 0.49, t)  # now it flies
    # A refused setpoint is counted, said once, and is no offboard signal.
    before = fc.last_valid_s
    assert not fc.rate_setpoint(ATTITUDE_IGNORE, (math.nan, 0.0, 0.0), 0.49, t + 0.01)
    assert fc.refused_rate_setpoints == 1 and fc.last_valid_s == before
    assert any("non-finite body rate" in e.text for e in fc.drain_events())
    # Silence for COM_OF_LOSS_T: the COM_OBL_RC_ACT action (Hold) with a failsafe.
    loss = float(fc.params["COM_OF_LOSS_T"])
    fc.update(t + loss - 0.01, x)
    assert fc.mode is Mode.OFFBOARD
    fc.update(t + loss + 0.01, x)
    assert fc.mode is Mode.HOLD and fc.failsafe and not fc.rates_active


def test_the_last_offboard_kind_flies(fc, airframe):
    from quadpayload.sim.vehicle.flight_controller import Mode

    fc, x = fc
    t = 0.0
    for _ in range(60):
        fc.motor_command([0.7] * 4, t)
        t += 0.02
    assert fc.set_mode(Mode.OFFBOARD, x, t) == 0
    np.testing.assert_allclose(fc.rotor_command(x, 0.004), 0.7 * airframe.omega_max_rad_s)
    fc.rate_setpoint(ATTITUDE_IGNORE, (0.0, 0.0, 0.0), 0.49, t)
    omega = fc.rate_loop_step(t, x, np.zeros(3))
    # Zero rates at the hover thrust: every rotor at its hover speed (THR_MDL_FAC = 1).
    np.testing.assert_allclose(omega, airframe.hover_speed_rad_s, rtol=1e-3)
    np.testing.assert_allclose(fc.rotor_command(x, 0.004), omega)


# ----------------------------------------------------------------------------- lockstep
def _send_rates(conn, k: int, rates: tuple[float, float, float], thrust: float) -> None:
    conn.mav.set_attitude_target_send(k * 4, 1, 1, ATTITUDE_IGNORE, [1.0, 0.0, 0.0, 0.0],
                                      *rates, thrust)  # fmt: skip


def _fly_rate_step(axis: int, hover_thrust: float, n_after: int):
    """Lockstep vehicle: hover setpoints, OFFBOARD, then a STEP_RAD_S step on ``axis``.

    Returns (vehicle, FRD rates at the step, FRD rates per step after it, their vehicle
    times, OFFBOARD entry time, step time), all on the vehicle clock.
    """
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    # Ideal telemetry (ATTITUDE exact and on time: the loop itself is measured), the truth
    # stream for the lockstep ticks, and the nominal preset's rotor lag in the physics.
    vehicle = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{port}",), lockstep=True,
                                           lockstep_period_s=PERIOD_S, spawn=HOVER,
                                           realism="ideal", truth=True))  # fmt: skip
    vehicle.physics.set_motor_lag(ROTOR_LAG_S)
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    offboard_at, step_at = 300, 330  # 1.2 s of setpoints before OFFBOARD (PX4: > 1 s)
    rates, times, t_entry, t_step = [], [], None, None
    sp = [0.0, 0.0, 0.0]
    try:
        for k in range(step_at + n_after + 1):
            att = None
            while True:
                m = recv(conn, ("ATTITUDE", "PAYLOAD_STATE"), 5.0)
                assert m is not None, f"no telemetry for step {k}"
                if m.get_type() == "ATTITUDE":
                    att = m
                else:
                    t_now = m.time_usec * 1e-6
                    break
            if k == offboard_at:
                conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
                t_entry = t_now
            if k == step_at:
                sp[axis] = STEP_RAD_S
                t_step = t_now
                before = (att.rollspeed, att.pitchspeed, att.yawspeed)
            if k > step_at:
                rates.append((att.rollspeed, att.pitchspeed, att.yawspeed))
                times.append(t_now)
            _send_rates(conn, k, tuple(sp), hover_thrust)
    finally:
        vehicle.stop()
        thread.join(5.0)
        conn.close()
    assert vehicle.fc.mode.name == "OFFBOARD", "the vehicle did not stay in OFFBOARD"
    return vehicle, np.array(before), np.array(rates), np.array(times), t_entry, t_step


def _linear_rate_step(axis, airframe, rates: RateLoopParams, lag_s, dt_s, t_entry, t_step,
                      times):  # fmt: skip
    """The linear model of PID + allocator + thrust curve + rotor lag on one axis, run as the
    vehicle runs it: gyro samples every 1 / IMU_GYRO_RATEMAX from OFFBOARD entry on the
    physics grid, the D term on the low-passed angular acceleration, first-order rotor lag
    updated per physics step. Returns the FRD rate at ``times`` (s)."""
    _, scale = px4_normalized_mix(airframe)
    inertia = airframe.inertia_kg_m2[axis]
    u0 = airframe.hover_speed_rad_s / airframe.omega_max_rad_s
    # Physical torque per normalized torque at hover: 1/scale through the thrust curve slope
    # (thrust = CT u^2, so d thrust / d t = 2 CT u0 du/dt, and the mix is per CT).
    kappa = 2.0 * u0 * float(thrust_curve_slope(u0, rates.thrust_model_factor)) / scale[axis]
    kp, ki, kd = rates.gain_p[axis], rates.gain_i[axis], rates.gain_d[axis]
    period = 1.0 / rates.loop_rate_hz
    decay = math.exp(-dt_s / lag_s) if lag_s > 0 else 0.0
    w = rho = cmd = integ = af = yq = 0.0
    next_sample, last = t_entry, None
    out, t = [], t_entry
    n_end = round((times[-1] - t_entry) / dt_s)
    want = {round((tt - t_entry) / dt_s) for tt in times}
    for n in range(n_end + 1):
        t = t_entry + n * dt_s
        if n in want:
            out.append((t, w))
        if t >= next_sample - 1e-9:
            dt_c = period if last is None else t - last
            last = t
            next_sample += period
            sp = STEP_RAD_S if t >= t_step - 1e-9 else 0.0
            a_d = dt_c / (dt_c + 1.0 / (2 * math.pi * rates.dgyro_cutoff_hz))
            af += a_d * (rho / inertia - af)
            e = sp - w
            tau = kp * e + integ - kd * af
            integ = float(np.clip(integ + ki * e * dt_c, -rates.int_lim[axis], rates.int_lim[axis]))
            if axis == 2 and rates.yaw_torque_cutoff_hz > 0:
                a_y = dt_c / (dt_c + 1.0 / (2 * math.pi * rates.yaw_torque_cutoff_hz))
                yq += a_y * (tau - yq)
                tau = yq
            cmd = kappa * tau
        rho = cmd + (rho - cmd) * decay
        w += dt_s * rho / inertia
    return np.array([v for _, v in out])


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
def test_rate_step_in_offboard_follows_px4s_rate_loop(axis, airframe):
    from quadpayload.bridge.control.rate_plant import rate_loop_model

    params = _params()
    rates = RateLoopParams.from_params(params)
    hover_t = rate_loop_model(airframe, rates).hover_thrust
    n_after = 200 if axis == 2 else 75
    vehicle, before, got, times, t_entry, t_step = _fly_rate_step(axis, hover_t, n_after)
    y = got[:, axis]
    assert np.all(np.abs(before) < 0.02 * STEP_RAD_S)  # steady hover on the rate loop
    # Right sign, within PX4's typical rise time (vehicle clock).
    t10 = times[np.argmax(y >= 0.1 * STEP_RAD_S)]
    t90 = times[np.argmax(y >= 0.9 * STEP_RAD_S)]
    assert y.max() >= 0.9 * STEP_RAD_S, f"never reached 90 % (max {y.max():.3f} rad/s)"
    assert t90 - t10 <= RISE_LIMIT_S[axis], f"rise time {t90 - t10:.3f} s"
    # Other axes stay quiet.
    for other in {0, 1, 2} - {axis}:
        assert np.max(np.abs(got[:, other])) < 0.1 * STEP_RAD_S
    lag = vehicle.physics.integrator.motor_lag_s
    lin = _linear_rate_step(axis, airframe, rates, lag, vehicle.config.dt_s, t_entry, t_step,
                            times)  # fmt: skip
    err = np.max(np.abs(y - lin)) / STEP_RAD_S
    assert err < 0.05, f"simulated and linear rate loop differ by {100 * err:.1f} % of the step"


def test_refused_setpoints_are_said_over_mavlink_and_never_fly():
    from tests.vehicle_support import running_vehicle

    with running_vehicle() as (vehicle, conn):
        # An attitude setpoint (no ATTITUDE_IGNORE): refused with one STATUSTEXT.
        conn.mav.set_attitude_target_send(1, 1, 1, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5)
        text = recv(conn, "STATUSTEXT", 5.0, lambda m: "Attitude setpoint refused" in m.text)
        assert text is not None
        # For another system: ignored, not even counted.
        conn.mav.set_attitude_target_send(2, 7, 1, ATTITUDE_IGNORE, [1.0, 0.0, 0.0, 0.0],
                                          0.0, 0.0, 0.0, 0.5)  # fmt: skip
        conn.mav.set_attitude_target_send(3, 1, 1, ATTITUDE_IGNORE, [1.0, 0.0, 0.0, 0.0],
                                          0.0, 0.0, 0.0, 0.5)  # fmt: skip
        assert recv(conn, "HEARTBEAT", 5.0) is not None
        deadline = 50
        while vehicle.counters["rate_messages"] < 2 and deadline:
            assert recv(conn, "ATTITUDE", 1.0) is not None
            deadline -= 1
        stats = vehicle.stats()
    assert stats["refused_rate_setpoints"] == 1
    assert stats["rate_messages"] == 2  # the one for system 7 never reached the controller
    assert stats["applied_rate_setpoints"] == 0 and stats["mode"] == "HOLD"
