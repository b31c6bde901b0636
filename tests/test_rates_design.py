"""The rates design: the plant through PX4's rate loop, synthesis on it, certificates."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import scipy.linalg as sla

from quadpayload.bridge.control.errors import CertificateFailedError, GainsFileError
from quadpayload.bridge.control.rate_plant import (
    THRUST_UNIT,
    design_model,
    extend_full,
    loop_margins,
    rate_loop_model,
)
from quadpayload.bridge.control.rates_law import RatesLaw, rates_feedforward
from quadpayload.bridge.control.rates_synthesis import (
    MIN_RETURN_DIFFERENCE,
    RatesDesign,
    certify_rates,
    synthesize_rates,
)
from quadpayload.bridge.flight.outputs import MotorCommandError
from quadpayload.bridge.flight.outputs_rates import check_rates_command
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, RateLoopParams, read_params
from quadpayload.sim.plant.model import Plant, hover
from quadpayload.sim.plant.state import DPHI, DPSI, DTHETA, DZP, PAYLOAD_POSITION, XP, YP

RATES = RateLoopParams.from_params(read_params(DEFAULT_PARAMS_PATH).params)
TAU = 0.02


_DESIGNS: dict = {}


@pytest.fixture(scope="module")
def designs(airframe):
    """Rates designs, synthesized when first asked for (module cache)."""

    class _Lazy(dict):
        def __missing__(self, design):
            _DESIGNS.setdefault(design, synthesize_rates(design, airframe, RATES, TAU))
            return _DESIGNS[design]

    return _Lazy()


def _step(A: np.ndarray, b: np.ndarray, c: np.ndarray, t_s: float, dt: float = 1e-3):
    n = A.shape[0]
    M = sla.expm(np.block([[A, b[:, None]], [np.zeros((1, n + 1))]]) * dt)
    z, y = np.zeros(n), []
    for _ in range(round(t_s / dt)):
        z = M[:n, :n] @ z + M[:n, n]
        y.append(c @ z)
    return np.array(y)


def test_full_model_hovers_and_its_rate_loops_track_with_the_px4_gains(airframe):
    full = rate_loop_model(airframe, RATES, TAU)
    # 16 plant states, 3 integrators, 3 filtered accelerations, the yaw filter, 4 rotors.
    assert full.n == 27
    # THR_MDL_FAC = 1 and thrust = CT u^2: the hover thrust is the hover output squared.
    u0 = airframe.hover_speed_rad_s / airframe.omega_max_rad_s
    assert full.hover_thrust == pytest.approx(u0**2)
    for axis in range(3):
        A, b, c = full.rate_response(axis)
        y = _step(A, b, c, 20.0, dt=5e-3)
        assert y[-1] == pytest.approx(1.0, abs=0.01)  # integral action: no steady error
        assert 0.0 < y.max() < 1.3


def test_design_model_keeps_the_19_states_and_the_rate_loops_speed(airframe):
    full = rate_loop_model(airframe, RATES, TAU)
    m = design_model(full)
    assert m.Abar.shape == (19, 19) and m.Bu.shape == (19, 4)
    tau = full.rate_time_constants_s()
    # FRD roll rate = phi', pitch = -theta', yaw = -psi' (the flip P).
    assert m.Abar[DPHI, DPHI] == pytest.approx(-1 / tau[0])
    assert m.Bu[DPHI, 0] == pytest.approx(1 / tau[0])
    assert m.Bu[DTHETA, 1] == pytest.approx(-1 / tau[1])
    assert m.Bu[DPSI, 2] == pytest.approx(-1 / tau[2])
    # Thrust: a unit design input (THRUST_UNIT of collective) lifts the payload by
    # 4 CT THRUST_UNIT / total mass (the rotors are quadratic and THR_MDL_FAC = 1).
    ct = airframe.rotors[0].thrust_coef_n
    assert m.Bu[DZP, 3] == pytest.approx(4 * ct * THRUST_UNIT / airframe.total_mass_kg, rel=1e-6)
    # Each axis's equivalent lag: its full step response reaches 1 - 1/e at tau.
    for axis in range(3):
        A, b, c = full.rate_response(axis)
        y = _step(A, b, c, 2.0, dt=1e-4)
        assert y[round(tau[axis] / 1e-4) - 1] == pytest.approx(1 - np.exp(-1), abs=2e-3)


@pytest.mark.parametrize(
    "design",
    ["mixed", "lqr", pytest.param("h2", marks=pytest.mark.slow),
     pytest.param("hinf", marks=pytest.mark.slow)],
)  # fmt: skip
def test_rates_designs_are_certified_with_px4s_rate_loop_inside(design, designs, airframe):
    rd = designs[design]
    assert rd.result.K.shape == (4, 19)
    cert = rd.certificate
    assert cert["abscissa"] < -0.1
    for name, m in cert["margins"].items():
        assert m["min_return_difference"] >= MIN_RETURN_DIFFERENCE, name
        assert m["phase_margin_deg"] > 30.0, name
    # The certificate is the full model's, computed independently here.
    Abar, Bbar, Csel = extend_full(rate_loop_model(airframe, RATES, TAU))
    ev = np.linalg.eigvals(Abar - Bbar @ rd.result.K @ Csel)
    assert max(ev.real) == pytest.approx(cert["abscissa"], rel=1e-6)


def test_certificate_refuses_a_gain_the_rate_loop_cannot_carry(designs, airframe):
    rd = designs["lqr"]
    hot = dataclasses.replace(rd.result, K=rd.result.K * 40.0)
    with pytest.raises(CertificateFailedError, match="rate loop"):
        certify_rates(hot, airframe, RATES, TAU)


def test_loop_margins_of_a_known_loop():
    # L(s) = k / (s (s + 1)): phase margin from |L(jw)| = 1, no finite upward gain margin.
    k = 2.0
    A = np.array([[0.0, 1.0], [0.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    KC = np.array([[k, 0.0]])
    m = loop_margins(A, B, KC, np.logspace(-2, 2, 20000))[0]
    wc = np.sqrt((-1 + np.sqrt(1 + 4 * k**2)) / 2)
    assert m["phase_margin_deg"] == pytest.approx(90 - np.degrees(np.arctan(wc)), abs=0.05)
    assert m["gain_margin_up"] == np.inf


def test_rates_gains_file_round_trips_and_is_checked_on_load(designs, airframe, tmp_path):
    rd = designs["mixed"]
    path = tmp_path / "rates.json"
    rd.save(path)
    back = RatesDesign.load(path, airframe)
    np.testing.assert_array_equal(back.result.K, rd.result.K)
    assert back.rates == RATES and back.motor_tau_s == TAU
    other = dataclasses.replace(airframe, payload_mass_kg=0.2)
    with pytest.raises(GainsFileError, match="another airframe"):
        RatesDesign.load(path, other)
    data = json.loads(path.read_text())
    data["design_result"]["K"] = (np.array(data["design_result"]["K"]) * 40).tolist()
    path.write_text(json.dumps(data))
    with pytest.raises(CertificateFailedError):
        RatesDesign.load(path, airframe)
    path.write_text("{")
    with pytest.raises(GainsFileError, match="not a readable"):
        RatesDesign.load(path, airframe)


def test_rates_law_engages_bumplessly_and_keeps_the_limits(designs, airframe):
    rd = designs["mixed"]
    plant = Plant.from_airframe(airframe)
    h = hover(plant, (0.0, 0.0, 2.0))
    v_hover = rates_feedforward(h.x0, h.u0, airframe, RATES)
    assert v_hover[:3] == pytest.approx([0, 0, 0]) and v_hover[3] == pytest.approx(rd.hover_thrust)
    law = RatesLaw(rd.result.K, RATES.rate_max_rad_s)
    x = h.x0.copy()
    x[[XP, YP]] += 0.05  # the payload is off its hover point at engagement
    now = np.array([0.01, -0.02, 0.0, rd.hover_thrust + 0.01])
    law.engage(0.0, x, h.x0, v_hover, now)
    np.testing.assert_allclose(law.update(0.0, x, h.x0, v_hover), now, atol=1e-9)
    far = h.x0.copy()
    far[PAYLOAD_POSITION] += (30.0, -30.0, -30.0)
    v = law.update(0.004, far, h.x0, v_hover)
    assert np.all(np.abs(v[:3]) <= np.array(RATES.rate_max_rad_s) + 1e-12)
    assert 0.0 <= v[3] <= 1.0 and law.saturated.any()
    check_rates_command(v, RATES.rate_max_rad_s)  # what the law gives, the output accepts


def test_rates_output_refuses_bad_commands_whole():
    lim = RATES.rate_max_rad_s
    for bad in ([0, 0, 0, 1.2], [0, 0, np.nan, 0.5], [10.0, 0, 0, 0.5], [0, 0, 0]):
        with pytest.raises(MotorCommandError):
            check_rates_command(bad, lim)
