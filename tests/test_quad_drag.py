"""Wind acts on the quad too: linear drag at its centre (SIM_DRAG_QUAD, PX4 SIH's SIH_KDV)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadpayload.firmware_params import Airframe, ParamSet
from quadpayload.sim.plant import drag
from quadpayload.sim.plant.hybrid import HybridIntegrator
from quadpayload.sim.plant.kinematics import rho, rho_accel, rho_rate
from quadpayload.sim.plant.model import Plant, accelerations, energy, hover
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    DALPHA,
    DBETA,
    Q_ALPHA,
    Q_BETA,
    Q_XP,
    Q_YP,
    Q_ZP,
)
from quadpayload.sim.vehicle.sensing import served_params
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.test_vehicle_sensing import AIRFRAME, PERIOD_S, U_HOVER, _fly

PLANT = Plant.from_airframe(Airframe.paper())
MP, MQ, LR = PLANT.params[0], PLANT.params[1], PLANT.params[2]


def _quad_acceleration(x, qdd):
    r = rho_accel(x[ALPHA], x[BETA], x[DALPHA], x[DBETA], qdd[Q_ALPHA], qdd[Q_BETA])
    return np.array([qdd[Q_XP], qdd[Q_YP], qdd[Q_ZP]]) + LR * np.array(r)


def test_the_quad_drag_moves_the_whole_system_by_newton():
    """At hover (level, at rest, thrust balancing the weight) in a 2 m/s north / -1.5 m/s west
    air on k = 0.2 N/(m/s): the drag k v_air gives mP aP + mQ aQ = F, all of it on the quad at
    first (the cable hangs plumb); the same force on the payload goes to the payload alone."""
    h = hover(PLANT)
    x = h.x0.copy()
    k, air = 0.2, np.array([2.0, -1.5, 0.0])
    f = k * air
    qdd = accelerations(PLANT, x, h.u0, None, k, air)
    a_p = np.array([qdd[Q_XP], qdd[Q_YP], qdd[Q_ZP]])
    a_q = _quad_acceleration(x, qdd)
    assert MP * a_p + MQ * a_q == pytest.approx(f, abs=1e-9)
    assert a_q[:2] == pytest.approx(f[:2] / MQ, abs=1e-9)
    assert a_p[:2] == pytest.approx([0.0, 0.0], abs=1e-9)
    qdd_p = accelerations(PLANT, x, h.u0, f)
    assert qdd_p[[Q_XP, Q_YP]] == pytest.approx(f[:2] / MP, abs=1e-9)
    assert _quad_acceleration(x, qdd_p)[:2] == pytest.approx([0.0, 0.0], abs=1e-9)
    # It is a drag: a quad moving with the air feels none.
    moving = x.copy()
    moving[[1, 3]] = air[:2]  # payload (hence quad, cable still) at the air's velocity
    assert _quad_acceleration(moving, accelerations(PLANT, moving, h.u0, None, k, air))[
        :2
    ] == pytest.approx([0.0, 0.0], abs=1e-9)
    # No drag: today's accelerations, bitwise.
    assert np.array_equal(accelerations(PLANT, x, h.u0, None, 0.0, air),
                          accelerations(PLANT, x, h.u0))  # fmt: skip


def test_the_integrator_carries_the_drag_and_its_work():
    """One second at hover in 3 m/s of air on k = 0.2 N/(m/s), taut: the system's north
    momentum grows by the drag's impulse, between k (w - v_Q(end)) t and k w t; the work
    tracked (the drag's included) is the energy gained; calm air changes nothing."""
    h = hover(PLANT)
    k, w = 0.2, 3.0
    it = HybridIntegrator(PLANT, h.x0.copy(), dt_s=1e-3, omega=h.u0, track_work=True)
    calm = HybridIntegrator(PLANT, h.x0.copy(), dt_s=1e-3, omega=h.u0, track_work=True)
    it.quad_drag_n_s_m, it.air_nwu_m_s[:] = k, (w, 0.0, 0.0)
    calm.quad_drag_n_s_m = k
    q0 = _quad_position(it.x)
    it.step(h.u0, 1000)
    calm.step(h.u0, 1000)
    x = it.x
    assert it.cable_taut
    v_q = np.array([x[1], x[3], x[5]]) + LR * np.array(
        rho_rate(x[ALPHA], x[BETA], x[DALPHA], x[DBETA])
    )
    momentum = MP * np.array([x[1], x[3], x[5]]) + MQ * v_q
    assert k * (w - v_q[0]) * 1.0 < momentum[0] < k * w * 1.0
    assert abs(momentum[1]) < 1e-9 and abs(momentum[2]) < 1e-3
    assert _quad_position(x)[0] > q0[0]
    gained = energy(PLANT, x) - energy(PLANT, h.x0)
    assert gained > 0.02
    assert it.input_work_j == pytest.approx(gained, rel=1e-6)
    assert np.allclose(calm.x, h.x0, atol=1e-12)  # calm air, quad at rest: no drag


def _quad_position(x):
    return np.array([x[0], x[2], x[4]]) + LR * np.array(rho(x[ALPHA], x[BETA]))


def test_presets_ideal_and_nominal_have_no_quad_drag_harsh_ekf2s_momentum_drag():
    base = ParamSet.defaults()
    # nominal (the schema's default): calm air, no drag, as the payload's SIM_DRAG_PAY.
    assert base[drag.PARAM] == 0.0 == drag.DEFAULT_N_S_M
    assert served_params(base.replace(SIM_DRAG_QUAD=3.0), "nominal", None)[drag.PARAM] == 0.0
    # harsh: EKF2_MCOEF on what the shipped rotors carry.
    af = Airframe.from_file()
    assert drag.AIRFRAME_MASS_KG == pytest.approx(af.quad_mass_kg + af.payload_mass_kg)
    assert drag.EKF2_DRAG_N_S_M == pytest.approx(0.15 * drag.AIRFRAME_MASS_KG)
    assert served_params(base.replace(SIM_DRAG_QUAD=3.0), "ideal", None)[drag.PARAM] == 0.0
    assert served_params(base, "harsh", None)[drag.PARAM] == pytest.approx(0.09)
    assert served_params(base.replace(SIM_DRAG_QUAD=3.0), None, None)[drag.PARAM] == 3.0


def _drift(wind_n_m_s: float, k_n_s_m: float, n_after: int = 500):
    """The lockstep vehicle hangs level in HOLD (ideal realism), then in one step gets
    SIM_DRAG_QUAD and SIM_WIND_N over the parameter protocol and OFFBOARD with the rotors at
    hover: left to the air for ``n_after`` steps. Returns (flight, that step's PAYLOAD_STATEs)."""
    switch = 300  # PX4 wants a second of setpoints before OFFBOARD

    def hook(k, conn, u):
        if k == switch:
            for name, value in (("SIM_DRAG_QUAD", k_n_s_m), ("SIM_WIND_N", wind_n_m_s)):
                conn.mav.param_set_send(1, 1, name.encode(), value, qp.MAV_PARAM_TYPE_REAL32)
            conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        return [U_HOVER] * 4 + [0.0] * 4

    f = _fly(switch + 1 + n_after, realism="ideal", hook=hook)
    return f, [m for t, m in f.seen["PAYLOAD_STATE"] if t >= switch * PERIOD_S]


def _quad_north_velocity(ps) -> float:
    """The quad's north velocity from PAYLOAD_STATE: the payload's + L d/dt rho (NED)."""
    return ps.vx - AIRFRAME.cable_length_m * math.cos(ps.beta) * ps.beta_rate


def test_a_steady_wind_drifts_the_quad_and_payload_downwind_on_the_vehicle_clock():
    """3 m/s of air moving north on SIM_DRAG_QUAD = 1 N/(m/s), rotors at hover, level: nothing
    but the quad's drag pushes horizontally, so the system's north momentum grows by the
    integral of k (w - v_Q) dt, step by step on the vehicle clock; it drifts towards
    w (1 - exp(-k t / M)). Calm air with the same drag, or wind without it, leaves the vehicle
    where it is."""
    w, k = 3.0, 1.0
    f, states = _drift(w, k)
    modes = [m for _, m in f.seen["COMMAND_ACK"] if m.command == 176]
    assert modes and modes[-1].result == qp.MAV_RESULT_ACCEPTED
    mp, mq = AIRFRAME.payload_mass_kg, AIRFRAME.quad_mass_kg
    v_q = np.array([_quad_north_velocity(ps) for ps in states])
    momentum = mp * np.array([ps.vx for ps in states]) + mq * v_q
    # The drag's impulse step by step (the trapezoid rule on the 4 ms telemetry).
    impulse = np.cumsum(k * (w - 0.5 * (v_q[:-1] + v_q[1:])) * PERIOD_S)
    assert momentum[1:] - momentum[0] == pytest.approx(impulse, rel=1e-3, abs=1e-4)
    t = len(states[1:]) * PERIOD_S  # 2 s
    v_cm = momentum[-1] / (mp + mq)
    assert v_cm == pytest.approx(w * (1.0 - math.exp(-k * t / (mp + mq))), rel=0.15)
    assert max(abs(ps.vy) for ps in states) < 1e-3  # north wind: no east drift
    for wind, coeff in ((0.0, 1.0), (3.0, 0.0)):
        _, states = _drift(wind, coeff, n_after=250)
        assert max(abs(ps.vx) + abs(_quad_north_velocity(ps)) for ps in states) < 1e-3
