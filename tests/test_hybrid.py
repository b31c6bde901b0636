"""Hybrid cable model in the air: the taut phase is the paper's model, transitions conserve
what they must (momentum in the jerk) and never add energy, the cable never overstretches."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadpayload.sim.plant import cable_kernels as slack
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.contact import cable_jerk
from quadpayload.sim.plant.hybrid import (
    BodyState,
    HybridIntegrator,
    bodies_to_paper,
    taut_to_bodies,
)
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import accelerations, hover
from quadpayload.sim.plant.state import ALPHA, BETA, DALPHA, DBETA, RATES, THETA, ZP


def collective(plant, thrust_n: float) -> np.ndarray:
    """Equal rotor speeds giving a total thrust, rad/s (a level quad gets no torque)."""
    return np.full(4, math.sqrt(max(thrust_n, 0.0) / float(np.sum(plant.airframe.kf))))


def total_momentum(plant, integ: HybridIntegrator) -> np.ndarray:
    mp, mq = plant.params[0], plant.params[1]
    return mq * integ.quad_velocity_m_s + mp * integ.payload_velocity_m_s


class TestTautPhaseIsThePaperModel:
    def test_hover_is_bitwise_the_taut_only_integrator(self, plant):
        h = hover(plant, position_m=(0.0, 0.0, 2.0))
        a, b = Integrator(plant, h.x0), HybridIntegrator(plant, h.x0)
        for n in (1, 7, 250, 1, 1000):
            a.step(h.u0, n)
            b.step(h.u0, n)
            assert np.array_equal(a.x, b.x)
            assert a.t_s == b.t_s
        assert b.cable_taut and not b.events

    def test_perturbed_flight_with_changing_commands_lag_and_wind_is_bitwise_identical(self, plant):
        rng = np.random.default_rng(7)
        h = hover(plant, position_m=(0.0, 0.0, 3.0))
        x0 = h.x0.copy()
        x0[RATES] += rng.normal(0.0, 0.05, 8)
        wind = np.array([0.02, -0.01, 0.0])
        a = Integrator(plant, x0, motor_lag_s=0.02, ext_force_n=wind)
        b = HybridIntegrator(plant, x0, motor_lag_s=0.02, ext_force_n=wind)
        for _ in range(150):
            u = h.u0 + rng.normal(0.0, 3.0, 4)
            n = int(rng.integers(1, 12))
            a.step(u, n)
            b.step(u, n)
            assert np.array_equal(a.x, b.x)
            assert np.array_equal(a.omega, b.omega)
        assert b.cable_taut and not b.events

    def test_cached_accelerations_are_bitwise_the_model_and_only_for_their_inputs(self, plant):
        rng = np.random.default_rng(3)
        h = hover(plant, position_m=(0.0, 0.0, 3.0))
        b = HybridIntegrator(plant, h.x0)
        assert b.cached_accelerations() is None  # nothing stepped yet
        for _ in range(20):
            b.step(h.u0 + rng.normal(0.0, 3.0, 4), int(rng.integers(1, 6)))
            cached = b.cached_accelerations()
            assert cached is not None
            assert np.array_equal(cached, accelerations(plant, b.x, b.omega, b.ext_force_n))
        b.ext_force_n = np.array([0.1, 0.0, 0.0])  # the cache was made without this force
        assert b.cached_accelerations() is None
        lagged = HybridIntegrator(plant, h.x0, motor_lag_s=0.02)
        lagged.step(h.u0 * 1.1, 3)  # cached for the next step's speeds, not the current ones
        assert lagged.cached_accelerations() is None

    def test_a_new_plant_mid_flight_steps_as_a_fresh_integrator_of_it_would(self, plant):
        import dataclasses

        from quadpayload.sim.plant.model import Plant

        h = hover(plant, position_m=(0.0, 0.0, 3.0))
        heavier = Plant.from_airframe(dataclasses.replace(plant.airframe, payload_mass_kg=0.08))
        b = HybridIntegrator(plant, h.x0)
        b.step(h.u0 * 1.01, 5)  # leaves a cached stage computed with the old plant
        b.set_plant(heavier)
        assert b.cached_accelerations() is None
        fresh = HybridIntegrator(heavier, b.x.copy(), omega=b.omega.copy(), t_s=b.t_s)
        b.step(h.u0 * 1.01, 7)
        fresh.step(h.u0 * 1.01, 7)
        assert np.array_equal(b.x, fresh.x)

    def test_writing_into_the_returned_state_takes_effect_as_with_the_taut_only_integrator(
        self, plant
    ):
        h = hover(plant, position_m=(0.0, 0.0, 2.0))
        a, b = Integrator(plant, h.x0), HybridIntegrator(plant, h.x0)
        a.step(h.u0, 5)
        b.step(h.u0, 5)
        a.x[DALPHA] += 0.3  # a nudge to the cable angle rate, written in place
        b.x[DALPHA] += 0.3
        a.step(h.u0, 50)
        b.step(h.u0, 50)
        assert np.array_equal(a.x, b.x) and abs(b.x[ALPHA] - math.pi / 2) > 1e-3

    def test_tension_at_hover_carries_the_payload_weight(self, plant):
        h = hover(plant, position_m=(0.0, 0.0, 2.0))
        b = HybridIntegrator(plant, h.x0)
        b.step(h.u0, 10)
        mp, g = plant.params[0], plant.params[3]
        assert b.tension_n == pytest.approx(mp * g, rel=1e-12)

    @settings(max_examples=60, deadline=None)
    @given(
        st.lists(st.floats(-2.0, 2.0), min_size=16, max_size=16),
        st.floats(0.3, 2.8),
        st.floats(-1.2, 1.2),
    )
    def test_body_coordinates_are_the_same_state_and_energy(self, plant, values, alpha, beta):
        x = np.array(values)
        x[ZP] += 5.0
        x[ALPHA], x[BETA] = alpha, beta
        x[THETA] = np.clip(x[THETA], -1.2, 1.2)
        y = taut_to_bodies(x, plant.params[2])
        assert slack.cable_distance(y) == pytest.approx(plant.params[2], rel=1e-12)
        np.testing.assert_allclose(bodies_to_paper(y, alpha), x, rtol=1e-10, atol=1e-10)
        e_taut = kernels.energy(x, plant.params)
        assert slack.slack_energy(y, plant.params) == pytest.approx(e_taut, rel=1e-12, abs=1e-12)


class TestCableJerk:
    vec = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).map(np.array)

    @settings(max_examples=200, deadline=None)
    @given(st.floats(0.05, 5.0), st.floats(0.01, 2.0), vec, vec, vec, vec)
    def test_conserves_momentum_stops_separation_and_removes_energy(self, mq, mp, xq, vq, xp, vp):
        d = xq - xp
        if np.linalg.norm(d) < 1e-3:
            return
        n = d / np.linalg.norm(d)
        c = float(n @ (vq - vp))
        vq2, vp2, impulse = cable_jerk(mq, mp, xq, vq, xp, vp)
        np.testing.assert_allclose(mq * vq2 + mp * vp2, mq * vq + mp * vp, atol=1e-12)
        ke = 0.5 * (mq * vq @ vq + mp * vp @ vp)
        ke2 = 0.5 * (mq * vq2 @ vq2 + mp * vp2 @ vp2)
        if c > 0:
            assert float(n @ (vq2 - vp2)) == pytest.approx(0.0, abs=1e-12)
            mu = mq * mp / (mq + mp)
            assert ke - ke2 == pytest.approx(0.5 * mu * c * c, rel=1e-9, abs=1e-12)
            assert impulse == pytest.approx(mu * c, rel=1e-12)
            # Across the cable nothing changes.
            np.testing.assert_allclose(
                (vq2 - vp2) - n * (n @ (vq2 - vp2)), (vq - vp) - n * c, atol=1e-12
            )
        else:
            assert impulse == 0.0
            assert np.array_equal(vq2, vq) and np.array_equal(vp2, vp)

    @settings(max_examples=200, deadline=None)
    @given(vec, vec, vec)
    def test_with_the_quad_on_the_ground_the_ground_takes_the_vertical_impulse(self, xp, vq, vp):
        mq, mp = 0.55, 0.05
        xq = np.array([0.0, 0.0, 0.08])
        xp[2] = min(abs(xp[2]), 0.07)  # payload below the quad's centre: pulls it down
        vq[2] = 0.0
        if np.linalg.norm(xq - xp) < 1e-3:
            return
        n = (xq - xp) / np.linalg.norm(xq - xp)
        c = float(n @ (vq - vp))
        vq2, vp2, _ = cable_jerk(mq, mp, xq, vq, xp, vp, quad_on_ground=True)
        assert vq2[2] == 0.0
        assert float(n @ (vq2 - vp2)) == pytest.approx(min(c, 0.0) if c <= 0 else 0.0, abs=1e-12)
        np.testing.assert_allclose((mq * vq2 + mp * vp2)[:2], (mq * vq + mp * vp)[:2], atol=1e-12)
        ke = 0.5 * (mq * vq @ vq + mp * vp @ vp)
        ke2 = 0.5 * (mq * vq2 @ vq2 + mp * vp2 @ vp2)
        assert ke2 <= ke + 1e-12


class TestDropOntoTautCable:
    def test_payload_dropped_below_a_hovering_quad_jerks_taut_and_comes_to_rest_hanging(
        self, plant
    ):
        mp, mq, lr, g = plant.params[0], plant.params[1], plant.params[2], plant.params[3]
        fall_m = 0.2
        bodies = BodyState((0.0, 0.0, 3.0), payload_position_m=(0.0, 0.0, 3.0 - lr + fall_m))
        thrust = mq * g  # holds the quad alone while the cable is slack
        s = HybridIntegrator.from_bodies(plant, bodies, omega=collective(plant, thrust))
        assert not s.cable_taut
        p0 = total_momentum(plant, s)
        for _ in range(300):
            s.step(collective(plant, thrust), 1)
            p_expected = p0 + np.array([0.0, 0.0, (thrust - (mq + mp) * g) * s.t_s])
            np.testing.assert_allclose(total_momentum(plant, s), p_expected, atol=1e-12)
            assert s.cable_distance_m <= lr + 1e-3
        (jerk,) = s.events
        assert jerk.kind == "jerk+taut" and s.cable_taut
        t_hit = math.sqrt(2.0 * fall_m / g)
        assert jerk.t_s == pytest.approx(t_hit, abs=1e-9)
        mu = mq * mp / (mq + mp)
        assert jerk.energy_lost_j == pytest.approx(0.5 * mu * (g * t_hit) ** 2, rel=1e-7)
        # Now stop the pair with the collective (velocity feedback) and check it hangs.
        for _ in range(3000):
            thrust = (mq + mp) * (g - 4.0 * s.quad_velocity_m_s[2])
            s.step(collective(plant, thrust), 1)
        x = s.x
        assert s.cable_taut
        assert x[ALPHA] == pytest.approx(math.pi / 2, abs=1e-9)
        assert x[BETA] == pytest.approx(0.0, abs=1e-9)
        assert abs(x[DALPHA]) < 1e-9 and abs(x[DBETA]) < 1e-9
        assert np.linalg.norm(s.payload_velocity_m_s) < 1e-3
        assert s.tension_n == pytest.approx(mp * g, rel=1e-3)


class TestTransitionsInFlight:
    def test_payload_pushed_up_goes_slack_and_jerks_taut_with_energy_accounted(self, plant):
        mp, mq, lr, g = plant.params[0], plant.params[1], plant.params[2], plant.params[3]
        h = hover(plant, position_m=(0.0, 0.0, 5.0))
        s = HybridIntegrator(plant, h.x0, track_work=True)
        e0, p0 = s.energy_j, total_momentum(plant, s)
        ext_impulse = np.zeros(3)
        dissipated = 0.0
        thrust = (mq + mp) * g
        for k in range(1500):
            lift = np.array([0.01, 0.0, 2.0 * mp * g]) if k < 150 else np.zeros(3)
            s.ext_force_n = lift
            s.step(collective(plant, thrust), 1)
            ext_impulse += lift * s.dt_s
            d = e0 + s.input_work_j - s.energy_j
            assert d >= dissipated - 1e-9, "energy increased"
            dissipated = max(d, dissipated)
            assert s.cable_distance_m <= lr + 1e-3
            p_expected = p0 + ext_impulse + np.array([0, 0, (thrust - (mq + mp) * g) * s.t_s])
            np.testing.assert_allclose(total_momentum(plant, s), p_expected, atol=1e-9)
        kinds = [e.kind for e in s.events]
        assert kinds[0] == "slack" and "jerk+taut" in kinds
        assert all(e.energy_lost_j >= -1e-12 for e in s.events)
        assert dissipated > 1e-4

    def test_slack_onset_inside_a_step_is_located_where_the_tension_vanishes(self, plant):
        # A swinging payload pushed up by a steady force: the tension falls through zero in
        # the middle of a step, away from the step boundaries.
        mp, g = plant.params[0], plant.params[3]
        h = hover(plant, position_m=(0.0, 0.0, 5.0))
        x0 = h.x0.copy()
        x0[DALPHA] = 4.0
        ext = np.array([0.0, 0.0, 0.8 * mp * g])
        s = HybridIntegrator(plant, x0, ext_force_n=ext)
        while s.cable_taut and s.t_s < 2.0:
            s.step(h.u0, 1)
        (event, *_) = s.events
        assert event.kind == "slack"
        n_before = int(math.floor(event.t_s / s.dt_s + 1e-9))
        frac = event.t_s / s.dt_s - n_before
        assert 1e-6 < frac < 1.0 - 1e-6
        ref = Integrator(plant, x0, ext_force_n=ext)
        ref.step(h.u0, n_before)
        short = Integrator(plant, ref.x.copy(), dt_s=event.t_s - ref.t_s, ext_force_n=ext)
        short.step(h.u0, 1)
        qdd = accelerations(plant, short.x, h.u0, ext)
        rho = np.array(
            [
                -math.sin(short.x[BETA]),
                -math.cos(short.x[ALPHA]) * math.cos(short.x[BETA]),
                math.sin(short.x[ALPHA]) * math.cos(short.x[BETA]),
            ]
        )
        tension = rho @ (mp * qdd[:3] + np.array([0.0, 0.0, mp * g]) - ext)
        assert abs(tension) < 1e-8

    def test_runs_with_events_are_deterministic(self, plant):
        mp, g = plant.params[0], plant.params[3]

        def run():
            bodies = BodyState(
                (0.0, 0.0, 4.0),
                quad_velocity_m_s=(0.3, 0.0, 0.5),
                payload_position_m=(0.2, 0.1, 3.7),
                payload_velocity_m_s=(-0.5, 0.2, 1.0),
            )
            s = HybridIntegrator.from_bodies(plant, bodies)
            for k in range(300):
                push = 2.5 * mp * g if k % 100 < 20 else 0.0
                s.ext_force_n = np.array([0.05 * math.sin(k), 0.0, push])
                s.step(collective(plant, 5.5 + 2.0 * math.sin(k / 30.0)), 5)
            return s

        a, b = run(), run()
        assert len(a.events) >= 4
        assert np.array_equal(a.x, b.x) and a.events == b.events
