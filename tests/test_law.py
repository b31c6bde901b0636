"""Specification of the tracking law u = u_d + K ebar (quadpayload.bridge.control.law)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadpayload.bridge.control.law import LawConfig, LawError, TrackingLaw, state_error
from quadpayload.bridge.control.reference import ReferenceSample
from quadpayload.sim.plant.state import ALPHA, PSI, XP, YP, ZP

OMEGA_MAX = 1000.0
U0 = np.full(4, 700.0)


def hover_state(pos=(0.0, 0.0, 0.0)) -> np.ndarray:
    x = np.zeros(16)
    x[XP], x[YP], x[ZP] = pos
    x[ALPHA] = math.pi / 2
    return x


def random_gain(rng: np.random.Generator, scale: float = 50.0) -> np.ndarray:
    return rng.normal(0.0, scale, (4, 19))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def make_law(K, **kw) -> TrackingLaw:
    return TrackingLaw(K, LawConfig(OMEGA_MAX, **kw))


class TestControlLaw:
    def test_first_update_is_feedforward_plus_gain_times_error(self, rng):
        K = random_gain(rng, 5.0)
        law = make_law(K)
        x = hover_state() + rng.normal(0, 0.05, 16)
        x_d = hover_state((0.1, -0.2, 0.3))
        u = law.update(0.0, x, ReferenceSample(x_d, U0))
        ebar = np.concatenate([x_d - x, np.zeros(3)])
        np.testing.assert_allclose(u, U0 + K @ ebar, rtol=0, atol=1e-9)
        np.testing.assert_allclose(law.last_du, K @ ebar, atol=1e-9)

    def test_integral_state_integrates_payload_position_error(self, rng):
        K = random_gain(rng, 1.0)
        law = make_law(K)
        x = hover_state()
        x_d = hover_state((0.5, -0.25, 1.0))
        ref = ReferenceSample(x_d, U0)
        for k in range(11):
            law.update(0.004 * k, x, ref)
        np.testing.assert_allclose(law.integral_m_s, 0.04 * np.array([0.5, -0.25, 1.0]), rtol=1e-12)
        ebar = np.concatenate([x_d - x, law.integral_m_s])
        np.testing.assert_allclose(law.last_du, K @ ebar, atol=1e-9)

    def test_angle_errors_are_wrapped(self):
        x = hover_state()
        x[PSI] = math.radians(179.0)
        x_d = hover_state()
        x_d[PSI] = math.radians(-179.0)
        assert state_error(x_d, x)[14] == pytest.approx(math.radians(2.0), abs=1e-12)


class TestSaturationAndAntiWindup:
    def test_commands_stay_within_rotor_limits(self, rng):
        law = make_law(random_gain(rng, 5000.0))
        for k in range(50):
            x = hover_state() + rng.normal(0, 1.0, 16)
            u = law.update(0.004 * k, x, ReferenceSample(hover_state(), U0))
            assert np.all(u >= 0.0) and np.all(u <= OMEGA_MAX)
        assert law.saturated.any()

    def test_integration_stops_while_it_would_wind_a_saturated_rotor_further(self):
        # Only the z integral acts, on all rotors equally (collective thrust).
        K = np.zeros((4, 19))
        K[:, 4] = 200.0  # zP error
        K[:, 18] = 100.0  # integral of the zP error
        law = make_law(K)
        x = hover_state()
        ref = ReferenceSample(hover_state((0.0, 0.0, 2.0)), U0)  # u = 700 + 400 > 1000
        for k in range(250):
            u = law.update(0.004 * k, x, ref)
        np.testing.assert_allclose(u, OMEGA_MAX)
        assert law.saturated.all()
        assert not law.integrating
        assert law.integral_m_s[2] == pytest.approx(0.0)
        # Back inside the limits the integrator runs again.
        near = ReferenceSample(hover_state((0.0, 0.0, 0.5)), U0)
        law.update(1.0, x, near)
        assert law.integrating
        assert law.integral_m_s[2] == pytest.approx(0.5 * 0.004)

    def test_integration_continues_when_it_pulls_out_of_saturation(self):
        K = np.zeros((4, 19))
        K[:, 4] = 200.0
        K[:, 18] = 100.0
        law = make_law(K)
        x = hover_state()
        law.update(0.0, x, ReferenceSample(hover_state((0.0, 0.0, 0.5)), U0))
        for k in range(1, 200):  # windup of +0.5 m * 0.8 s with the rotors inside limits
            law.update(0.004 * k, x, ReferenceSample(hover_state((0.0, 0.0, 0.5)), U0))
        before = law.integral_m_s[2]
        # A large negative error saturates low, the integral moving down pulls away from
        # the upper limit but further into the lower one: frozen.
        law.update(0.8, x, ReferenceSample(hover_state((0.0, 0.0, -5.0)), U0))
        assert law.saturated.all()
        assert law.integral_m_s[2] == pytest.approx(before)


class TestBumplessTransfer:
    def test_engage_reproduces_the_rotor_speeds_in_use(self, rng):
        K = random_gain(rng, 20.0)
        law = make_law(K, bumpless_tau_s=0.5)
        x = hover_state() + rng.normal(0, 0.01, 16)
        ref = ReferenceSample(hover_state(), U0)
        omega_now = U0 + np.array([5.0, -3.0, 4.0, 2.0])
        law.engage(0.0, x, ref, omega_now)
        np.testing.assert_allclose(law.update(0.0, x, ref), omega_now, atol=1e-9)

    def test_engage_offset_decays_with_its_time_constant(self, rng):
        K = random_gain(rng, 20.0)
        law = make_law(K, bumpless_tau_s=0.5)
        x = hover_state()
        ref = ReferenceSample(hover_state(), U0)
        omega_now = U0 + np.array([5.0, -5.0, 5.0, -5.0])  # a pure yaw difference
        law.engage(0.0, x, ref, omega_now)
        off0 = law.offset_rad_s(0.0)
        assert np.linalg.norm(off0) > 1.0  # the integrators cannot express yaw
        np.testing.assert_allclose(law.offset_rad_s(0.5), off0 * math.exp(-1.0), rtol=1e-12)

    def test_gain_swap_keeps_the_command(self, rng):
        law = make_law(random_gain(rng, 20.0))
        x = hover_state() + rng.normal(0, 0.01, 16)
        ref = ReferenceSample(hover_state((0.02, 0.0, 0.01)), U0)
        for k in range(10):
            u_before = law.update(0.004 * k, x, ref)
        law.set_gains(random_gain(rng, 20.0))
        # Same instant, same state: the new gain gives the same command.
        np.testing.assert_allclose(law.update(0.004 * 9, x, ref), u_before, atol=1e-9)

    def test_a_gain_swap_with_new_hover_speeds_keeps_the_command(self, rng):
        law = make_law(random_gain(rng))
        x = hover_state((0.0, 0.0, 0.0))
        old = ReferenceSample(hover_state((0.02, 0.0, 0.01)), U0)
        new = ReferenceSample(old.x_d, U0 + np.array([12.0, 11.0, 12.5, 11.5]))  # heavier
        for k in range(10):
            u_before = law.update(0.004 * k, x, old)
        law.set_gains(random_gain(rng, 20.0), u_d_shift=new.u_d - old.u_d)
        np.testing.assert_allclose(law.update(0.004 * 9, x, new), u_before, atol=1e-9)
        # and the offset that carries the shift decays: the new u_d takes over
        later = law.offset_rad_s(0.004 * 9 + 10 * law.config.bumpless_tau_s)
        assert np.all(np.abs(later) < 1e-3 * np.abs(new.u_d - old.u_d).max())

    def test_reset_forgets_integral_and_engagement(self, rng):
        law = make_law(random_gain(rng))
        ref = ReferenceSample(hover_state((1.0, 0.0, 0.0)), U0)
        law.update(0.0, hover_state(), ref)
        law.update(0.1, hover_state(), ref)
        assert np.any(law.integral_m_s != 0)
        law.reset()
        assert not law.engaged
        np.testing.assert_array_equal(law.integral_m_s, np.zeros(3))


class TestRefusals:
    def test_non_finite_state_is_refused_and_leaves_the_law_unchanged(self, rng):
        law = make_law(random_gain(rng))
        ref = ReferenceSample(hover_state((1.0, 0.0, 0.0)), U0)
        law.update(0.0, hover_state(), ref)
        law.update(0.1, hover_state(), ref)
        before = law.integral_m_s
        bad = hover_state()
        bad[3] = math.nan
        with pytest.raises(LawError, match="NaN"):
            law.update(0.2, bad, ref)
        np.testing.assert_array_equal(law.integral_m_s, before)

    def test_non_finite_reference_is_refused(self, rng):
        law = make_law(random_gain(rng))
        with pytest.raises(LawError):
            law.update(0.0, hover_state(), ReferenceSample(hover_state(), np.full(4, np.inf)))
        assert not law.engaged

    @pytest.mark.parametrize("shape", [(4, 16), (19, 4), (4,)])
    def test_gain_of_wrong_shape_is_refused(self, shape):
        with pytest.raises(LawError, match="4 x 19"):
            TrackingLaw(np.zeros(shape), LawConfig(OMEGA_MAX))

    def test_time_going_backwards_is_refused(self, rng):
        law = make_law(random_gain(rng))
        ref = ReferenceSample(hover_state(), U0)
        law.update(1.0, hover_state(), ref)
        with pytest.raises(LawError, match="backwards"):
            law.update(0.5, hover_state(), ref)

    def test_state_of_wrong_shape_is_refused(self, rng):
        law = make_law(random_gain(rng))
        with pytest.raises(LawError, match="shape"):
            law.update(0.0, np.zeros(15), ReferenceSample(hover_state(), U0))
