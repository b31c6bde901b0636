"""The default design configuration reproduces the paper's Section 4 qualitatively.

The step: payload from (0, 0, 0) to (-1, 1, 1) m (world, z up), u = u0 + K ebar, checked on
the linear closed loop (matrix exponential) and on the nonlinear plant
(quadpayload.sim.plant.integrate). Rise time is the 10-90 % rise of each axis, averaged over the
three axes (the responses overshoot, so a rise time of the distance to go would depend on where the
overshoot happens to cross 90 %).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from quadpayload.bridge.control import certificates as cert
from quadpayload.bridge.control.design import DesignConfig
from quadpayload.bridge.control.synthesis import synthesize
from quadpayload.bridge.control.tracking import extended_model, step_initial_error, weighted_output

TARGET_M = (-1.0, 1.0, 1.0)
DURATION_S = 20.0


@pytest.fixture(scope="module")
def designs(airframe):
    return {d: synthesize(d, airframe) for d in ("h2", "hinf", "mixed")}


def linear_step(model, K, dt_s=0.01):
    """Error trajectory (n, 19) and rotor speeds (n, 4) of the linear closed loop."""
    phi = expm((model.Abar - model.Bu @ K) * dt_s)
    n = int(round(DURATION_S / dt_s)) + 1
    E = np.empty((n, 19))
    E[0] = step_initial_error(TARGET_M)
    for k in range(1, n):
        E[k] = phi @ E[k - 1]
    return np.arange(n) * dt_s, E, model.u0 + E @ K.T


def nonlinear_step(plant, K, dt_s=1e-3):
    """Same step on the nonlinear plant, control at every physics step (1 kHz)."""
    from quadpayload.sim.plant.integrate import Integrator
    from quadpayload.sim.plant.model import hover

    h = hover(plant)
    xd = hover(plant, TARGET_M).x0
    integ = Integrator(plant, h.x0.copy(), dt_s=dt_s)
    n = int(round(DURATION_S / dt_s))
    E = np.empty((n + 1, 19))
    W = np.empty((n, 4))
    integral = np.zeros(3)
    for k in range(n):
        e = xd - integ.x
        E[k, :16], E[k, 16:] = e, integral
        W[k] = h.u0 + K @ E[k]
        integ.step(W[k], 1)
        integral += dt_s * e[[0, 2, 4]]
    E[n, :16], E[n, 16:] = xd - integ.x, integral
    return np.arange(n + 1) * dt_s, E, W


def metrics(t, E, omega):
    rises = []
    for i in (0, 2, 4):
        progress = 1.0 - E[:, i] / E[0, i]
        rises.append(t[np.argmax(progress >= 0.9)] - t[np.argmax(progress >= 0.1)])
    dist = np.linalg.norm(E[:, [0, 2, 4]], axis=1)
    outside = np.flatnonzero(dist > 0.05 * dist[0])
    return {
        "rise_s": float(np.mean(rises)),
        "settle_s": float(t[min(outside[-1] + 1, t.size - 1)]),
        "rms_rate": float(np.sqrt(np.mean(np.sum(E[:, [11, 13, 15]] ** 2, axis=1)))),
        "swing_rad": float(np.max(np.abs(E[:, [6, 8]]))),
        "final_m": float(dist[-1]),
        "omega_min": float(omega.min()),
        "omega_max": float(omega.max()),
    }


def check_paper_claims(m, airframe, mixed_settle_s=6.0):
    """The paper's Section 4 claims (qualitative: it gives no numbers), the final error and
    the rotor range; and our own bound on the mixed design's 5 % settling time."""
    h2, hinf, mixed = m["h2"], m["hinf"], m["mixed"]
    assert h2["rise_s"] > max(hinf["rise_s"], mixed["rise_s"])
    assert abs(hinf["rise_s"] - mixed["rise_s"]) <= 0.25 * min(hinf["rise_s"], mixed["rise_s"])
    assert h2["rms_rate"] < mixed["rms_rate"] < hinf["rms_rate"]
    assert min(hinf["swing_rad"], mixed["swing_rad"]) > h2["swing_rad"]
    for d in m.values():
        assert d["final_m"] < 0.02
        assert 0.0 <= d["omega_min"] and d["omega_max"] <= airframe.omega_max_rad_s
    assert mixed["settle_s"] <= mixed_settle_s


def test_linear_closed_loop_shows_the_papers_behaviour(designs, airframe):
    model = extended_model(airframe)
    m = {d: metrics(*linear_step(model, r.K)) for d, r in designs.items()}
    check_paper_claims(m, airframe)


def test_nonlinear_plant_shows_the_papers_behaviour(designs, airframe, plant):
    m = {d: metrics(*nonlinear_step(plant, r.K)) for d, r in designs.items()}
    check_paper_claims(m, airframe)


def test_low_frequency_gain_of_t_zinf_w(designs, airframe):
    model = extended_model(airframe)
    zi = weighted_output(DesignConfig().hinf)

    def sigma(design):
        K = designs[design].K
        return cert.sigma_max(model.Abar - model.Bu @ K, model.Bw, zi.C + zi.D @ K, 0.01)

    assert sigma("mixed") <= 2.0 * sigma("hinf")
    assert sigma("mixed") < sigma("h2")
    assert sigma("hinf") < sigma("h2")


#: The issue's lagging, delayed airframe (issue 16): rotor lag 30 ms, loop delay 4 ms, law at
#: 250 Hz.
LAG_S, DELAY_S, RATE_HZ = 0.03, 0.004, 250.0


def test_designed_on_the_lag_and_delay_model_the_three_designs_keep_the_papers_behaviour(
    airframe, plant
):
    # On that airframe the paper's own H-infinity gain diverges (test_paper.py's strict
    # xfail); designed on the rotor-lag and delay model (``synth --rotor-lag 0.03 --delay
    # 0.004``), flown on the nonlinear plant with that lag and delay, without the prefilter,
    # the three designs order as the paper says.
    from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
    from quadpayload.bridge.control.augment import augment, pad_output
    from quadpayload.bridge.control.augmented_law import make_law
    from quadpayload.bridge.control.law import LawConfig
    from quadpayload.bridge.control.reference import StepReference
    from quadpayload.bridge.control.robust import synthesize_augmented
    from quadpayload.bridge.control.uncertainty import Augmentation

    aug = Augmentation(rotor_lag_s=LAG_S, delay_s=DELAY_S, control_rate_hz=RATE_HZ)
    model = augment(extended_model(airframe), aug)
    zi = pad_output(weighted_output(DesignConfig().hinf), model.n)
    m, sigma = {}, {}
    for design in ("h2", "hinf", "mixed"):
        K = synthesize_augmented(design, airframe, augmentation=aug).K
        law = make_law(K, aug, LawConfig(plant.omega_max_rad_s))
        cfg = SimConfig(duration_s=DURATION_S, motor_lag_s=LAG_S, loop_delay_s=DELAY_S)
        tr = simulate(plant, law, StepReference(plant, target_m=TARGET_M), cfg)
        m[design] = metrics(tr.t_s, tr.x_d - tr.x, tr.omega_cmd)
        sigma[design] = cert.sigma_max(model.closed_loop(K), model.B1, zi.C + zi.D @ K, 0.01)
    # Measured 2026-12-17: rise h2 1.59, hinf 0.68, mixed 0.67 s; RMS attitude rate 0.040,
    # 0.152, 0.127 rad/s; swing 0.10, 0.25, 0.25 rad; mixed settles (5 %) in 6.18 s, past
    # the 6 s that the ideal plant's tests ask: the lag costs it 1.3 s.
    check_paper_claims(m, airframe, mixed_settle_s=6.5)
    assert sigma["mixed"] <= 2.0 * sigma["hinf"]
    assert sigma["mixed"] < sigma["h2"] and sigma["hinf"] < sigma["h2"]
