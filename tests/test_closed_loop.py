"""Specification of the in-process closed loop (quadpayload.bridge.analysis.closed_loop) with a
real plant.

The gain here is an LQR computed independently of quadpayload.bridge.control.synthesis (scipy's
Riccati solver on the 19-state extended model built from quadpayload.sim.plant.model.linearize), so
these tests pin down the simulator and the law, not a particular synthesis.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from quadpayload.bridge.analysis.closed_loop import SimConfig, SimConfigError, simulate
from quadpayload.bridge.control.law import LawConfig, TrackingLaw
from quadpayload.bridge.control.reference import StepReference
from quadpayload.sim.plant.model import hover, linearize
from quadpayload.sim.plant.state import PAYLOAD_POSITION, ZP


@pytest.fixture(scope="module")
def lin(plant):
    return linearize(plant)


@pytest.fixture(scope="module")
def lqr_gain(lin):
    A, B = lin.A, lin.B
    Abar = np.zeros((19, 19))
    Abar[:16, :16] = A
    Abar[16 + np.arange(3), [0, 2, 4]] = 1.0
    Bu = np.vstack([B, np.zeros((3, 4))])
    q = np.ones(19)
    q[[0, 2, 4]] = 4.0
    q[16:] = 1.0
    Q = np.diag(q)
    R = np.eye(4) * 1e-4
    P = sla.solve_continuous_are(Abar, Bu, Q, R)
    K = np.linalg.solve(R, Bu.T @ P)  # du = K ebar, closed loop Abar - Bu K
    assert np.all(np.linalg.eigvals(Abar - Bu @ K).real < 0)
    return K


def make_law(plant, K):
    return TrackingLaw(K, LawConfig(plant.omega_max_rad_s))


def test_hover_reference_keeps_the_plant_in_hover(plant, lqr_gain):
    ref = StepReference(plant, target_m=(0.0, 0.0, 0.0))
    tr = simulate(plant, make_law(plant, lqr_gain), ref, SimConfig(duration_s=2.0))
    np.testing.assert_allclose(tr.x, np.broadcast_to(hover(plant).x0, tr.x.shape), atol=1e-9)
    np.testing.assert_allclose(tr.omega_applied, 700.0, atol=1e-6)


@pytest.fixture(scope="module", params=["lqr", "mixed"])
def any_gain(request, airframe, lqr_gain):
    """The local LQR gain, and the paper's mixed design from bridge.control.synthesis."""
    if request.param == "lqr":
        return lqr_gain
    from quadpayload.bridge.control.synthesis import synthesize

    return synthesize("mixed", airframe).K


def test_one_cm_step_matches_the_sampled_linear_closed_loop(plant, lin, any_gain):
    # Linear plant with the same zero-order hold, driven by the same law object.
    lqr_gain = any_gain
    cfg = SimConfig(duration_s=8.0, control_rate_hz=250.0, physics_rate_hz=1000.0)
    step_m = np.array([0.01, -0.01, 0.01])
    ref = StepReference(plant, target_m=tuple(step_m))
    nonlinear = simulate(plant, make_law(plant, lqr_gain), ref, cfg)

    T = 1.0 / cfg.control_rate_hz
    M = np.zeros((20, 20))
    M[:16, :16], M[:16, 16:] = lin.A, lin.B
    E = sla.expm(M * T)
    Ad, Bd = E[:16, :16], E[:16, 16:]
    law = make_law(plant, lqr_gain)
    x = lin.x0.copy()
    lin_pos = []
    for k in range(cfg.n_updates):
        lin_pos.append(x[PAYLOAD_POSITION].copy())
        u = law.update(k * T, x, ref.sample(k * T))
        x = lin.x0 + Ad @ (x - lin.x0) + Bd @ (u - lin.u0)
    diff = np.abs(nonlinear.position_m - np.array(lin_pos))
    step_size = np.max(np.abs(step_m))
    print(f"max |nonlinear - linear| = {np.max(diff) / step_size:.2e} of the step")
    assert np.max(diff) <= 0.02 * step_size
    # and the response is a real one: the payload does travel the step
    progress = nonlinear.position_m @ step_m / (step_m @ step_m)
    assert np.max(progress) > 0.9


def test_same_seed_gives_identical_trajectories(plant, lqr_gain):
    cfg = SimConfig(duration_s=2.0, noise_std_rad_s=5.0, seed=7, motor_lag_s=0.02)
    ref = StepReference(plant, target_m=(-0.2, 0.2, 0.2))
    a = simulate(plant, make_law(plant, lqr_gain), ref, cfg)
    b = simulate(plant, make_law(plant, lqr_gain), ref, cfg)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.omega_applied, b.omega_applied)
    c = simulate(plant, make_law(plant, lqr_gain), ref, SimConfig(**{**cfg.__dict__, "seed": 8}))
    assert np.max(np.abs(c.x - a.x)) > 1e-6


def test_input_noise_is_held_per_control_period_and_changes_the_motion(plant, lqr_gain):
    cfg = SimConfig(duration_s=1.0, noise_std_rad_s=10.0, seed=1)
    ref = StepReference(plant, target_m=(0.0, 0.0, 0.0))
    tr = simulate(plant, make_law(plant, lqr_gain), ref, cfg)
    noise = tr.omega_applied - tr.omega_cmd
    assert 5.0 < np.std(noise) < 15.0
    assert np.max(np.abs(tr.x[:, ZP])) > 1e-5


def test_integral_action_rejects_a_constant_wind_on_the_payload(plant, lqr_gain):
    cfg = SimConfig(duration_s=20.0, wind_force_n=(0.1, -0.05, 0.0))
    ref = StepReference(plant, target_m=(0.0, 0.0, 0.0))
    law = make_law(plant, lqr_gain)
    tr = simulate(plant, law, ref, cfg)
    peak = np.max(np.linalg.norm(tr.position_m, axis=1))
    assert peak > 0.01  # the wind does push the payload
    assert np.linalg.norm(tr.position_m[-1]) < 0.05 * peak
    assert np.linalg.norm(law.integral_m_s) > 1e-3  # and the integrators hold it


def test_motor_lag_slows_the_response_but_it_still_converges(plant, lqr_gain):
    ref = StepReference(plant, target_m=(0.0, 0.0, 0.1))
    ideal = simulate(plant, make_law(plant, lqr_gain), ref, SimConfig(duration_s=10.0))
    lagged = simulate(
        plant, make_law(plant, lqr_gain), ref, SimConfig(duration_s=10.0, motor_lag_s=0.05)
    )
    assert np.max(np.abs(lagged.x - ideal.x)) > 1e-4
    assert abs(lagged.position_m[-1, 2] - 0.1) < 0.005


def test_rotor_saturation_is_applied_and_recorded(plant, lqr_gain):
    ref = StepReference(plant, target_m=(0.0, 0.0, 5.0))
    tr = simulate(plant, make_law(plant, lqr_gain), ref, SimConfig(duration_s=1.0))
    assert tr.saturated.any()
    assert np.all(tr.omega_applied <= plant.omega_max_rad_s)
    assert np.all(tr.omega_applied >= 0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"physics_rate_hz": 1000.0, "control_rate_hz": 300.0}, "integer multiple"),
        ({"control_rate_hz": 2000.0}, "integer multiple"),
        ({"duration_s": -1.0}, "duration_s"),
        ({"noise_std_rad_s": float("nan")}, "noise_std_rad_s"),
        ({"wind_force_n": (0.0, float("inf"), 0.0)}, "wind_force_n"),
    ],
)
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(SimConfigError, match=match):
        SimConfig(**kwargs)


def test_control_rate_is_configurable(plant, lqr_gain):
    ref = StepReference(plant, target_m=(0.0, 0.0, 0.1))
    tr = simulate(
        plant, make_law(plant, lqr_gain), ref, SimConfig(duration_s=1.0, control_rate_hz=100.0)
    )
    np.testing.assert_allclose(np.diff(tr.t_s), 0.01)
    assert len(tr.t_s) == 101
