"""The plant model: agreement with Newton-Euler, hover equilibrium, energy, singularities."""

from __future__ import annotations

import numpy as np
import pytest

from quadpayload.firmware_params import ModelError, SingularConfigurationError
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.integrate import Integrator, saturate_rotors
from quadpayload.sim.plant.model import accelerations, energy, hover, state_derivative
from quadpayload.sim.plant.state import (
    ALPHA,
    ANGLE_RATES,
    BETA,
    DBETA,
    DZP,
    N_STATES,
    PAYLOAD_VELOCITY,
    PHI,
    PSI,
    THETA,
)
from tests import newton_euler

PAPER_KF = 3.0e-6
PAPER_LQ = float(np.float32(0.17))  # as stored in CA_ROTOR*_PX/PY (REAL32)


def _random_states(rng: np.random.Generator, n: int):
    for _ in range(n):
        x = np.empty(N_STATES)
        x[:ALPHA] = rng.uniform(-3, 3, 6)
        x[ALPHA] = rng.uniform(0.2, np.pi - 0.2)
        x[BETA] = rng.uniform(-1.3, 1.3)  # |beta| < pi/2: non-singular
        x[PHI] = rng.uniform(-1.3, 1.3)
        x[THETA] = rng.uniform(-1.3, 1.3)  # |theta| < pi/2: non-singular
        x[PSI] = rng.uniform(-np.pi, np.pi)
        x[ANGLE_RATES] = rng.uniform(-4, 4, 5)
        omega = rng.uniform(0, 1000, 4)
        ext = rng.uniform(-1, 1, 3)
        yield x, omega, ext


class TestAgainstNewtonEuler:
    def test_accelerations_agree_at_1000_random_states_and_inputs(self, plant, airframe):
        rng = np.random.default_rng(20261213)
        kM = abs(airframe.rotors[0].moment_ratio_m) * airframe.kf[0] / PAPER_LQ
        worst = 0.0
        for x, omega, ext in _random_states(rng, 1000):
            ours = accelerations(plant, x, omega, ext)
            ref = newton_euler.accelerations(
                x,
                omega,
                mP=airframe.payload_mass_kg,
                mQ=airframe.quad_mass_kg,
                Lr=airframe.cable_length_m,
                g=airframe.gravity_m_s2,
                inertia=airframe.inertia_kg_m2,
                kF=airframe.kf[0],
                kM=kM,
                LQ=PAPER_LQ,
                ext=ext,
            )
            scale = max(1.0, np.max(np.abs(ref)))
            worst = max(worst, np.max(np.abs(ours - ref)) / scale)
        assert worst < 1e-9, f"largest relative disagreement {worst:.3g}"

    def test_paper_rotor_forces_give_the_airframe_mixer(self, airframe):
        # The mixer derived from CA_ROTOR* must reproduce eq. (4)-(5) rotor by rotor.
        kM = abs(airframe.rotors[0].moment_ratio_m) * airframe.kf[0] / PAPER_LQ
        for i in range(4):
            omega = np.zeros(4)
            omega[i] = 1.0
            F, tau = newton_euler.paper_body_wrench(omega, airframe.kf[0], kM, PAPER_LQ)
            np.testing.assert_allclose(
                airframe.mixer[:, i], np.concatenate([F, tau]), rtol=1e-12, atol=1e-20
            )


class TestHover:
    def test_hover_is_an_equilibrium(self, plant):
        h = hover(plant)
        qdd = accelerations(plant, h.x0, h.u0)
        assert np.max(np.abs(qdd)) < 1e-12

    def test_hover_speed_is_700_rad_s_for_the_paper_airframe(self, plant):
        h = hover(plant)
        np.testing.assert_allclose(h.u0, 700.0, rtol=1e-6)
        assert h.x0[ALPHA] == pytest.approx(np.pi / 2) and h.x0[BETA] == 0.0

    def test_hover_anywhere_is_an_equilibrium(self, plant):
        h = hover(plant, position_m=(-1.0, 1.0, 1.0))
        assert np.max(np.abs(state_derivative(plant, h.x0, h.u0))) < 1e-12

    def test_holding_hover_speeds_keeps_hover_for_ten_seconds(self, plant):
        h = hover(plant)
        integ = Integrator(plant, h.x0)
        integ.step(h.u0, 10_000)
        assert np.max(np.abs(integ.x - h.x0)) < 1e-9


class TestEnergy:
    def test_energy_is_conserved_with_rotors_stopped(self, plant):
        rng = np.random.default_rng(7)
        x0 = hover(plant).x0
        x0[PAYLOAD_VELOCITY] = rng.uniform(-1, 1, 3)
        x0[ALPHA] += 0.4
        x0[BETA] = -0.3
        x0[ANGLE_RATES] = rng.uniform(-2, 2, 5)
        integ = Integrator(plant, x0, omega=np.zeros(4))
        e0 = energy(plant, integ.x)
        worst = 0.0
        for _ in range(100):  # 10 s in 0.1 s chunks, checking along the way
            integ.step(np.zeros(4), 100)
            worst = max(worst, abs(energy(plant, integ.x) - e0) / abs(e0))
        assert integ.t_s == pytest.approx(10.0)
        assert worst < 1e-6

    def test_energy_is_kinetic_plus_potential(self, plant, airframe):
        x = hover(plant).x0
        x[DZP] = 2.0  # everything rising at 2 m/s, payload at z = 0, quad at z = Lr
        m, g = airframe.total_mass_kg, airframe.gravity_m_s2
        expected = 0.5 * m * 4.0 + airframe.quad_mass_kg * g * airframe.cable_length_m
        assert energy(plant, x) == pytest.approx(expected, rel=1e-12)


class TestBadInput:
    @pytest.mark.parametrize("index, value", [(8, np.pi / 2), (8, -np.pi / 2), (12, np.pi / 2)])
    def test_singular_configuration_raises_a_clear_error(self, plant, index, value):
        x = hover(plant).x0
        x[index] = value
        with pytest.raises(SingularConfigurationError, match="singular"):
            accelerations(plant, x, np.full(4, 700.0))

    def test_integrating_into_a_singularity_raises_instead_of_returning_nan(self, plant):
        x = hover(plant).x0
        x[BETA] = np.pi / 2 - 1e-4
        x[DBETA] = 50.0  # beta swings through pi/2 within the next steps
        integ = Integrator(plant, x)
        with pytest.raises(ModelError):
            integ.step(np.full(4, 700.0), 1000)

    def test_nan_state_or_input_is_refused(self, plant):
        x = hover(plant).x0
        with pytest.raises(ModelError, match="NaN"):
            accelerations(plant, np.full(16, np.nan), np.full(4, 700.0))
        with pytest.raises(ModelError, match="NaN"):
            accelerations(plant, x, np.array([700.0, np.nan, 700.0, 700.0]))
        with pytest.raises(ModelError):
            saturate_rotors(np.array([np.inf, 0, 0, 0]), 1000.0)

    def test_a_nan_rotor_command_is_refused_and_nothing_moves(self, plant):
        h = hover(plant)
        integ = Integrator(plant, h.x0)
        with pytest.raises(ModelError, match="NaN"):
            integ.step(np.array([700.0, np.nan, 700.0, 700.0]), 10)
        np.testing.assert_array_equal(integ.x, h.x0)
        assert integ.t_s == 0.0

    def test_wrong_shapes_are_refused(self, plant):
        with pytest.raises(ModelError, match="shape"):
            accelerations(plant, np.zeros(8), np.zeros(4))

    def test_rotor_commands_saturate_to_zero_and_omega_max(self, plant):
        np.testing.assert_array_equal(
            saturate_rotors(np.array([-5.0, 0.0, 500.0, 2000.0]), 1000.0), [0, 0, 500, 1000]
        )


def test_kernels_report_status_codes_not_exceptions(plant):
    x = hover(plant).x0
    x[BETA] = np.pi / 2
    status = kernels.accelerations(
        x, np.zeros(6), np.zeros(3), plant.params, np.empty(8), np.empty((5, 5)), np.empty((3, 3))
    )
    assert status == kernels.SINGULAR
