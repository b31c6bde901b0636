"""Paper-frame state -> MAVLink fields: frames, body rates, specific force, tension, rates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.quaternion import Quaternion

from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import Plant, accelerations, hover
from quadpayload.sim.plant.state import ALPHA, DALPHA, DBETA, DXP, DYP, DZP, PHI, PSI, THETA
from quadpayload.sim.vehicle import streams
from quadpayload.sim.vehicle import telemetry as tm

angles = st.floats(-1.2, 1.2)
rates = st.floats(-3.0, 3.0)


def _snapshot(plant, x, omega=None):
    af = plant.airframe
    omega = hover(plant).u0 if omega is None else omega
    return tm.Snapshot(
        time_s=1.0,
        x=x,
        qdd=accelerations(plant, x, omega),
        u_px4=omega / af.omega_max_rad_s,
        cable_length_m=af.cable_length_m,
        payload_mass_kg=af.payload_mass_kg,
        gravity_m_s2=af.gravity_m_s2,
    )


@settings(max_examples=50, deadline=None)
@given(angles, angles, st.floats(-3.1, 3.1), rates, rates, rates)
def test_attitude_rates_are_body_rates_frd(phi, theta, psi, dphi, dtheta, dpsi):
    """Body rates from the rotation matrix's derivative (R^T R' = [w]x), flipped to FRD."""
    x = np.zeros(16)
    x[ALPHA] = math.pi / 2
    x[PHI:] = [phi, dphi, theta, dtheta, psi, dpsi]
    h = 1e-6
    r0 = tm.rotation_nwu_flu(phi - h * dphi, theta - h * dtheta, psi - h * dpsi)
    r1 = tm.rotation_nwu_flu(phi + h * dphi, theta + h * dtheta, psi + h * dpsi)
    rdot = (r1 - r0) / (2 * h)
    w = tm.rotation_nwu_flu(phi, theta, psi).T @ rdot
    omega_flu = np.array([w[2, 1], w[0, 2], w[1, 0]])
    assert tm.body_rates_frd(x) == pytest.approx(omega_flu * [1, -1, -1], abs=1e-6)


@settings(max_examples=50, deadline=None)
@given(angles, angles, st.floats(-3.1, 3.1))
def test_quaternion_matches_pymavlink(phi, theta, psi):
    x = np.zeros(16)
    x[PHI], x[THETA], x[PSI] = phi, theta, psi
    roll, pitch, yaw = tm.euler_ned(x)
    assert (roll, pitch) == (phi, -theta)
    ours = np.array(tm.quaternion_from_euler(roll, pitch, yaw))
    ref = np.array(Quaternion([roll, pitch, yaw]).q)
    assert ours == pytest.approx(ref, abs=1e-12) or ours == pytest.approx(-ref, abs=1e-12)


def test_ned_rotation_is_the_flipped_paper_rotation():
    """R_ned_frd = P R_nwu_flu P gives the MAVLink Euler angles (phi, -theta, -psi)."""
    phi, theta, psi = 0.3, -0.4, 1.1
    P = np.diag([1.0, -1.0, -1.0])
    r_ned = P @ tm.rotation_nwu_flu(phi, theta, psi) @ P
    assert r_ned == pytest.approx(tm.rotation_nwu_flu(phi, -theta, -psi), abs=1e-12)


def test_hover_imu_reads_minus_g_and_tension_is_payload_weight(plant):
    x = hover(plant, (0, 0, 2)).x0
    s = _snapshot(plant, x)
    g = plant.airframe.gravity_m_s2
    assert tm.specific_force_frd(s) == pytest.approx([0, 0, -g], abs=1e-9)
    assert tm.cable_tension_n(s) == pytest.approx(plant.airframe.payload_mass_kg * g)
    pos = tm.local_position_ned(s)
    assert (pos.x, pos.y, pos.z) == pytest.approx((0, 0, -2.5), abs=1e-12)


def test_quad_velocity_and_acceleration_are_derivatives_of_its_position(plant):
    """Lr rho, rho' and rho'' against finite differences along a real trajectory."""
    x0 = hover(plant, (0, 0, 2)).x0.copy()
    x0[DALPHA], x0[DBETA], x0[DXP] = 0.8, -0.5, 0.3
    omega = hover(plant).u0 * np.array([1.02, 0.99, 0.98, 1.01])
    integ = Integrator(plant, x0, dt_s=1e-4)
    lr = plant.airframe.cable_length_m
    xs = [integ.x.copy()]
    for _ in range(2):
        xs.append(integ.step(omega).copy())
    p = [tm.quad_position_nwu(x, lr) for x in xs]
    v_fd = (p[2] - p[0]) / 2e-4
    a_fd = (p[2] - 2 * p[1] + p[0]) / 1e-8
    assert tm.quad_velocity_nwu(xs[1], lr) == pytest.approx(v_fd, rel=1e-4, abs=1e-6)
    s = _snapshot(plant, xs[1], omega)
    assert tm.quad_acceleration_nwu(s) == pytest.approx(a_fd, rel=1e-3, abs=1e-3)


def test_swinging_payload_pulls_harder_than_its_weight(plant):
    x = hover(plant, (0, 0, 2)).x0.copy()
    x[DALPHA] = 2.0  # swinging through the bottom: centripetal force adds to tension
    s = _snapshot(plant, x)
    af = plant.airframe
    assert tm.cable_tension_n(s) > af.payload_mass_kg * af.gravity_m_s2 * 1.1


def test_geodetic_projection_keeps_distances():
    lat, lon = tm.local_to_geodetic(1000.0, 0.0, 47.397742, 8.545594)
    assert (lat - 47.397742) * math.pi / 180 * tm.EARTH_RADIUS_M == pytest.approx(1000.0, rel=1e-6)
    assert lon == pytest.approx(8.545594)
    lat, lon = tm.local_to_geodetic(0.0, 1000.0, 47.397742, 8.545594)
    east = math.radians(lon - 8.545594) * tm.EARTH_RADIUS_M * math.cos(math.radians(47.397742))
    assert east == pytest.approx(1000.0, rel=1e-4)


@pytest.mark.parametrize("tick_s", [0.001, 0.004])
def test_stream_schedule_keeps_every_rate_over_10_s(tick_s):
    sched = streams.StreamSchedule(streams.ONBOARD_RATES_HZ)
    counts = dict.fromkeys(tm.BUILDERS, 0)
    n = int(round(10.0 / tick_s))
    for k in range(n):
        for name in sched.due(k * tick_s):
            counts[name] += 1
    for name, hz in streams.ONBOARD_RATES_HZ.items():
        expected = min(hz, 1 / tick_s) * 10.0
        assert counts[name] == pytest.approx(expected, abs=1.01), name


def test_stream_interval_change_and_off():
    sched = streams.StreamSchedule(streams.ONBOARD_RATES_HZ)
    sched.set_interval("ATTITUDE", 0.1, 0.0)
    sched.set_interval("ODOMETRY", None, 0.0)
    counts = dict.fromkeys(tm.BUILDERS, 0)
    for k in range(2000):
        for name in sched.due(k * 1e-3):
            counts[name] += 1
    assert counts["ATTITUDE"] == 20
    assert counts["ODOMETRY"] == 0
    assert sched.interval_us("ODOMETRY") == -1
    sched.reset("ODOMETRY", 2.0)
    assert sched.interval_us("ODOMETRY") == round(1e6 / 30)


def test_payload_state_message_fields(plant):
    x = hover(plant, (1.0, 2.0, 3.0)).x0.copy()
    x[DXP], x[DYP], x[DZP] = 0.1, 0.2, 0.3
    m = tm.payload_state(_snapshot(plant, x))
    assert (m.x, m.y, m.z) == pytest.approx((1.0, -2.0, -3.0))
    assert (m.vx, m.vy, m.vz) == pytest.approx((0.1, -0.2, -0.3))
    assert m.alpha == pytest.approx(math.pi / 2) and m.beta == 0.0 and m.taut == 1


def test_plant_fixture_is_the_paper(plant):
    assert isinstance(plant, Plant)
