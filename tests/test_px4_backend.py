"""The vehicle as a PX4 SITL simulator backend, flown by a peer that speaks PX4's side of
simulator_mavlink (TCP, HIL_SENSOR out, HIL_ACTUATOR_CONTROLS in, lockstep).

Frames and units are checked against the physics truth: at rest the accelerometer reads
-g on body z (FRD), the gyro matches HIL_STATE_QUATERNION's rates, the baro altitude and the
GPS agree with the truth within their noise. Time is the vehicle's: every HIL_SENSOR is one
step of 4 ms after the one before, and the backend steps once per actuator message.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from quadpayload.sim.vehicle import hil_sensors as hs
from quadpayload.sim.vehicle.px4_backend import (
    Px4Backend,
    Px4BackendConfig,
    Px4BackendError,
    rotor_speed_fraction,
)
from quadpayload.sim.vehicle.px4_peer import Px4Peer
from quadpayload.sim.vehicle.telemetry import MAG_NED_GAUSS


def _start(**kwargs):
    backend = Px4Backend(Px4BackendConfig(port=0, connect_timeout_s=10.0, **kwargs))
    result: dict = {}

    def run():
        try:
            result["stats"] = backend.run()
        except Px4BackendError as exc:
            result["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    peer = Px4Peer(backend.address, backend.airframe)
    return backend, peer, thread, result


@pytest.fixture(scope="module")
def rest_flight():
    """2 s landed and disarmed, then a climb to 2.5 m (payload lifted), a hover, and a roll
    rate step of +0.5 rad/s for 0.2 s."""
    backend, peer, thread, result = _start(duration_s=12.0)
    try:
        peer.fly(2.0)
        rest = {k: list(v) for k, v in peer.log.messages.items()}
        peer.setpoint.armed, peer.setpoint.altitude_m = True, 2.5
        peer.fly(7.0)
        before_step = len(peer.log.of("HIL_SENSOR"))
        peer.setpoint.rates_frd_rad_s = (0.5, 0.0, 0.0)
        peer.fly(0.2)
        peer.setpoint.rates_frd_rad_s = None
        peer.fly(1.0)
    finally:
        peer.close()
    thread.join(timeout=30)
    return backend, peer, rest, before_step, result


def test_at_rest_the_accelerometer_reads_minus_g_on_body_z_and_the_gyro_zero(rest_flight):
    backend, _, rest, _, _ = rest_flight
    sensors = rest["HIL_SENSOR"][50:]  # after the payload settles on the ground
    acc = np.array([[s.xacc, s.yacc, s.zacc] for s in sensors])
    gyro = np.array([[s.xgyro, s.ygyro, s.zgyro] for s in sensors])
    noise = backend.config.noise
    tol_a = 5 * noise.accel_m_s2 / math.sqrt(len(sensors))
    tol_g = 5 * noise.gyro_rad_s / math.sqrt(len(sensors))
    g = backend.airframe.gravity_m_s2
    assert acc.mean(axis=0) == pytest.approx([0.0, 0.0, -g], abs=tol_a)
    assert gyro.mean(axis=0) == pytest.approx([0.0, 0.0, 0.0], abs=tol_g)
    assert acc.std(axis=0) == pytest.approx([noise.accel_m_s2] * 3, rel=0.25)


def test_at_rest_the_magnetometer_reads_earths_field_in_frd_and_baro_and_gps_the_spawn(rest_flight):
    backend, _, rest, _, _ = rest_flight
    sensors = [s for s in rest["HIL_SENSOR"][50:] if s.fields_updated & hs.FIELDS_BARO]
    assert sensors and all(s.fields_updated & hs.FIELDS_MAG for s in sensors)
    mag = np.array([[s.xmag, s.ymag, s.zmag] for s in sensors]).mean(axis=0)
    # Level, heading north (yaw 0): body FRD = NED.
    assert mag == pytest.approx(MAG_NED_GAUSS, abs=5 * backend.config.noise.mag_gauss)
    truth = rest["HIL_STATE_QUATERNION"][-1]
    alt_truth_m = truth.alt * 1e-3
    baro = np.array([s.pressure_alt for s in sensors])
    assert baro.mean() == pytest.approx(alt_truth_m, abs=5 * 0.05 / math.sqrt(len(baro)) + 1e-3)
    # The pressure is the ISA's at that altitude, and the temperature its lapse.
    s = sensors[-1]
    assert hs.isa_altitude_m(s.abs_pressure) == pytest.approx(s.pressure_alt, abs=0.05)
    gps = rest["HIL_GPS"][5:]
    lat = np.array([m.lat for m in gps]) * 1e-7
    lon = np.array([m.lon for m in gps]) * 1e-7
    north_m = (lat.mean() - truth.lat * 1e-7) * math.pi / 180 * 6371000.0
    east_m = (
        (lon.mean() - truth.lon * 1e-7)
        * math.pi
        / 180
        * 6371000.0
        * math.cos(math.radians(lat.mean()))
    )
    tol = 5 * backend.config.noise.gps_horizontal_m / math.sqrt(len(gps))
    assert abs(north_m) < tol and abs(east_m) < tol
    assert all(m.fix_type == 3 and m.satellites_visible >= 6 for m in gps)


def test_every_sensor_sample_is_one_step_after_the_last_and_the_backend_waits_for_each_answer(
    rest_flight,
):
    backend, peer, _, _, result = rest_flight
    times = np.array([s.time_usec for s in peer.log.of("HIL_SENSOR")])
    assert np.all(np.diff(times) == round(backend.config.step_s * 1e6))
    assert "error" not in result
    stats = result["stats"]
    # Lockstep: after PX4's first answer every step waits for its own answer, so the backend
    # never runs ahead: the peer sees one sample per answer plus the free steps before.
    assert stats["steps"] == stats["free_steps"] + stats["lockstep_steps"]
    assert stats["free_steps"] <= 3 and stats["lockstep_steps"] > 2000
    assert len(times) <= peer.answers + stats["free_steps"] + 1
    assert all(s.fields_updated & hs.FIELDS_IMU == hs.FIELDS_IMU for s in peer.log.of("HIL_SENSOR"))


def test_the_peer_lifts_the_payload_and_hovers_at_the_setpoint(rest_flight):
    _, peer, rest, _, _ = rest_flight
    alt0 = rest["HIL_STATE_QUATERNION"][0].alt * 1e-3
    hover = peer.log.of("HIL_STATE_QUATERNION")[-300:]
    heights = np.array([m.alt * 1e-3 - alt0 for m in hover])
    assert heights.mean() == pytest.approx(2.5, abs=0.15)
    payload = peer.log.of("PAYLOAD_STATE")[-1]
    assert payload.taut == 1 and -payload.z > 0.5  # hanging in the air below the quad


def test_a_roll_rate_step_reads_positive_on_the_gyro_and_matches_the_truth(rest_flight):
    backend, peer, _, before, _ = rest_flight
    sensors = peer.log.of("HIL_SENSOR")[before + 25 : before + 50]  # 0.1-0.2 s into the step
    states = peer.log.of("HIL_STATE_QUATERNION")
    by_time = {m.time_usec: m for m in states}
    pairs = [(s.xgyro, by_time[s.time_usec].rollspeed) for s in sensors if s.time_usec in by_time]
    assert len(pairs) > 20
    gyro, truth = np.array(pairs).T
    assert truth.mean() == pytest.approx(0.5, abs=0.1)
    assert np.abs(gyro - truth).max() < 5 * backend.config.noise.gyro_rad_s


def test_motor_outputs_are_esc_signals_clipped_with_a_nan_motor_stopped():
    u = np.array([0.0, 0.25, 0.5, 1.0])
    assert rotor_speed_fraction(u) == pytest.approx(u)
    assert rotor_speed_fraction(np.array([math.nan, -0.5, 2.0, 0.5])) == pytest.approx(
        [0.0, 0.0, 1.0, 0.5]
    )


def test_a_nan_actuator_message_is_refused_and_the_step_waits_for_a_valid_one():
    backend, peer, thread, result = _start(duration_s=0.1)
    try:
        sensor = peer.receive_until_sensor()
        peer.answer(sensor)  # the first answer turns lockstep on
        sensor = peer.receive_until_sensor()
        peer.answer(sensor, [math.nan] * 16)
        peer.answer(sensor, [0.0] * 16)
        peer.fly(0.05)
    finally:
        peer.close()
    thread.join(timeout=10)
    stats = result["stats"]
    assert stats["refused_actuator_messages"] == 1
    # Every answer but the refused one was taken (the last may still be in flight when the
    # backend's time is up), and no lockstep step went on without an answer.
    assert peer.answers - 2 <= stats["actuator_messages"] <= peer.answers - 1
    assert stats["lockstep_steps"] <= stats["actuator_messages"]


def test_a_silent_px4_stops_the_backend_with_a_clear_error():
    backend, peer, thread, result = _start(actuator_timeout_s=0.3)
    try:
        sensor = peer.receive_until_sensor()
        peer.answer(sensor)
        peer.receive_until_sensor()  # and no answer
        thread.join(timeout=10)
    finally:
        peer.close()
    assert "no HIL_ACTUATOR_CONTROLS" in str(result["error"])
    assert "PX4 stopped" in str(result["error"])


def test_a_busy_port_is_refused_in_one_line():
    first = Px4Backend(Px4BackendConfig(port=0))
    try:
        with pytest.raises(Px4BackendError, match="cannot listen on .*--port"):
            Px4Backend(Px4BackendConfig(port=first.address[1]))
    finally:
        first.close()


def test_the_cli_serves_a_peer_and_exits_cleanly_when_its_time_is_up():
    import subprocess
    import sys

    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe, read_params

    probe = Px4Backend(Px4BackendConfig(port=0))
    port = probe.address[1]
    probe.close()
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadpayload.bridge.cli", "sim", "--px4-backend", "--port",
         str(port), "--duration", "0.5"],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert f"listening on tcp 127.0.0.1:{port}" in proc.stderr.readline()
        peer = Px4Peer(
            ("127.0.0.1", port), Airframe.from_params(read_params(DEFAULT_PARAMS_PATH).params)
        )
        peer.fly(0.45)
        times = [s.time_usec for s in peer.log.of("HIL_SENSOR")]
        peer.close()
        assert proc.wait(timeout=30) == 0
    finally:
        proc.kill()
    assert times[0] == 0 and times[-1] >= 450_000


def test_the_rotors_lag_their_commands_by_the_vehicles_time_constant():
    """A step of PX4's motor outputs: the rotors reach 1 - 1/e of it after SIM_MOT_TAU, as
    on the vehicle (the presets' actuator models fly behind PX4 too)."""
    backend, peer, thread, result = _start(realism="nominal", actuator_timeout_s=30.0)
    tau = backend.sensing.realism.motor_tau_s
    assert tau == pytest.approx(0.03)
    peer.setpoint.armed = True
    try:
        for _ in range(10):  # lockstep on, rotors at rest
            peer.answer(peer.receive_until_sensor(), [0.0] * 16)
        steps = round(tau / backend.config.step_s)
        for _ in range(steps):
            peer.answer(peer.receive_until_sensor(), [0.6] * 4 + [0.0] * 12)
        peer.receive_until_sensor()  # the backend now waits for this step's answer
        omega = backend.physics.omega.copy()
    finally:
        peer.close()
        thread.join(timeout=10)
    target = 0.6 * backend.airframe.omega_max_rad_s
    elapsed = steps * backend.config.step_s
    np.testing.assert_allclose(omega, target * (1 - math.exp(-elapsed / tau)), rtol=0.02)


def test_the_harsh_presets_wind_pushes_the_payload_and_calm_air_does_not():
    forces = {}
    for realism in ("harsh", "ideal"):
        backend, peer, thread, _ = _start(realism=realism, actuator_timeout_s=30.0)
        try:
            peer.fly(0.4)
            forces[realism] = backend.physics.integrator.ext_force_n.copy()
        finally:
            peer.close()
            thread.join(timeout=10)
    assert np.linalg.norm(forces["harsh"]) > 1e-4  # drag of a 3-4 m/s wind with gusts
    assert np.all(forces["ideal"] == 0.0)
