"""The rotor-lag / delay-augmented design model and the law that runs its gains."""

from __future__ import annotations

import numpy as np
import pytest

from quadpayload.bridge.control import margins as mg
from quadpayload.bridge.control.augment import augment
from quadpayload.bridge.control.augmented_law import AugmentedLaw, make_law
from quadpayload.bridge.control.design import Augmentation, DesignConfigError
from quadpayload.bridge.control.law import LawConfig, LawError, TrackingLaw
from quadpayload.bridge.control.reference import ReferenceSample
from quadpayload.bridge.control.tracking import extended_model
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe
from quadpayload.sim.plant.model import Plant, linearize
from quadpayload.sim.plant.state import ALPHA, XP

AIRFRAME = Airframe.from_file(DEFAULT_PARAMS_PATH)
TAU, DELAY, RATE = 0.03, 0.004, 250.0


@pytest.fixture(scope="module")
def base():
    return extended_model(AIRFRAME)


@pytest.mark.parametrize(
    "aug",
    [
        Augmentation(rotor_lag_s=TAU, delay_s=DELAY, control_rate_hz=RATE),
        Augmentation(rotor_lag_s=TAU),
        Augmentation(delay_s=0.01),
    ],
)
def test_the_command_reaches_the_plant_through_pade_and_lag(base, aug):
    # Transfer from du to what drives the plant must be -Pade1(s) / (1 + s tau) (rotor
    # errors e_w = u_d - omega) or -Pade1(s) Bu (no rotor states).
    m = augment(base, aug)
    assert m.state_names == aug.state_names() and m.n == len(aug.state_names())
    h = aug.model_delay_s
    for w in (0.3, 3.0, 30.0, 300.0):
        s = 1j * w
        G = np.linalg.solve(s * np.eye(m.n) - m.A, m.B2)
        pade = (1 - s * h / 2) / (1 + s * h / 2)
        if aug.has_rotors:
            ew = G[19:23]  # the rotor states follow the 19 of ebar
            assert ew == pytest.approx(-pade / (1 + s * aug.rotor_lag_s) * np.eye(4), abs=1e-9)
        # ebar responds as the paper's model to the rotor speeds that arrive
        lag = 1 / (1 + s * aug.rotor_lag_s)
        paper = np.linalg.solve(s * np.eye(19) - base.Abar, -base.Bu)
        assert G[:19] == pytest.approx(paper * pade * lag, rel=1e-7, abs=1e-12)


def test_nominal_augmentation_is_the_paper_model(base):
    aug = Augmentation()
    assert aug.is_nominal and len(aug.state_names()) == 19
    m = augment(base, aug)
    assert np.array_equal(m.A, base.Abar) and np.array_equal(m.B2, -base.Bu)


def test_law_loop_has_the_design_poles_plus_observer_and_delay_copies(base):
    # With the design's tau and a first-order Pade delay on the plant, the loop of the law
    # as it runs (integrators, delay states, rotor observer) has exactly the design model's
    # closed-loop poles plus -1/tau (observer error) and -2/h (the plant's own delay states
    # against the law's copy), four each.
    aug = Augmentation(rotor_lag_s=TAU, delay_s=DELAY, control_rate_hz=RATE)
    m = augment(base, aug)
    # some stabilizing gain of the augmented model: LQR
    import scipy.linalg as sla

    P = sla.solve_continuous_are(m.A, m.B2, np.eye(m.n), np.eye(4) * 1e-2)
    K = -np.linalg.solve(np.eye(4) * 1e-2, m.B2.T @ P)
    lin = linearize(Plant.from_airframe(AIRFRAME))
    loop = mg.closed_loop_matrix(
        lin.A, lin.B, K, aug, rotor_lag_s=TAU, delay_s=aug.model_delay_s, pade_order=1
    )
    got = np.sort_complex(np.linalg.eigvals(loop))
    want = np.sort_complex(
        np.concatenate(
            [
                np.linalg.eigvals(m.closed_loop(K)),
                np.full(4, -1 / TAU),
                np.full(4, -2 / aug.model_delay_s),
            ]
        )
    )
    assert got == pytest.approx(want, rel=1e-6, abs=1e-6)


def test_bad_augmentation_is_refused():
    with pytest.raises(DesignConfigError, match="rotor_lag_s"):
        Augmentation(rotor_lag_s=-0.01)
    with pytest.raises(DesignConfigError, match="control_rate_hz"):
        Augmentation(control_rate_hz=0)


def _law(K, aug):
    return AugmentedLaw(K, aug, LawConfig(omega_max_rad_s=AIRFRAME.omega_max_rad_s))


def _ref(u_d):
    x_d = np.zeros(16)
    x_d[ALPHA] = np.pi / 2
    return ReferenceSample(x_d, np.asarray(u_d, dtype=float))


def test_observer_follows_the_feed_forward_with_the_rotor_lag():
    # K = 0: the law commands u_d; the observer's rotors follow a u_d step by exp(-t/tau).
    aug = Augmentation(rotor_lag_s=TAU)
    law = _law(np.zeros((4, 23)), aug)
    x = _ref(np.zeros(4)).x_d
    u0, u1 = np.full(4, 700.0), np.full(4, 750.0)
    law.engage(0.0, x, _ref(u0), u0)
    for k in range(1, 26):
        t = k * 0.004
        law.update(t, x, _ref(u1))
        # at the k-th update the rotors have seen u1 for (k - 1) periods
        want = 750.0 - 50.0 * np.exp(-(t - 0.004) / TAU)
        assert law.rotor_estimate_rad_s == pytest.approx(np.full(4, want), rel=1e-9)


def test_esc_telemetry_replaces_the_observer_while_fresh():
    aug = Augmentation(rotor_lag_s=TAU)
    K = np.zeros((4, 23))
    K[:, 19:23] = 0.5 * np.eye(4)  # du = 0.5 (u_d - omega)
    law = _law(K, aug)
    x = _ref(np.zeros(4)).x_d
    u_d = np.full(4, 700.0)
    law.engage(0.0, x, _ref(u_d), u_d)
    law.set_rotor_speeds(np.array([690.0, 700.0, 710.0, 700.0]), 0.0)
    u = law.update(0.004, x, _ref(u_d))
    assert u == pytest.approx(u_d + 0.5 * np.array([10.0, 0.0, -10.0, 0.0]))
    u = law.update(0.5, x, _ref(u_d))  # reading 0.5 s old: the observer (at u_d) is used
    assert law.last_rotor_error_rad_s == pytest.approx(u_d - law.rotor_estimate_rad_s)
    with pytest.raises(LawError):
        law.set_rotor_speeds(np.array([np.nan, 0, 0, 0]), 0.6)


def test_engage_is_bumpless_and_bad_gains_are_refused(base):
    aug = Augmentation(rotor_lag_s=TAU, delay_s=DELAY, control_rate_hz=RATE)
    rng = np.random.default_rng(1)
    K = rng.normal(size=(4, 27))
    law = _law(K, aug)
    x = _ref(np.zeros(4)).x_d.copy()
    x[XP] += 0.05
    omega = np.array([700.0, 710.0, 690.0, 705.0])
    law.engage(1.0, x, _ref(np.full(4, 700.0)), omega)
    assert law.update(1.0, x, _ref(np.full(4, 700.0))) == pytest.approx(omega, abs=1e-6)
    with pytest.raises(LawError, match="4 x 27"):
        _law(np.zeros((4, 19)), aug)
    with pytest.raises(LawError):
        _law(np.full((4, 27), np.nan), aug)
    assert isinstance(make_law(np.zeros((4, 19)), None, law.config), TrackingLaw)
    assert isinstance(make_law(K, aug, law.config), AugmentedLaw)
