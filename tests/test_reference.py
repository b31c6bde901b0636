"""Specification of the references (quadpayload.bridge.control.reference): the paper's step and
the star."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadpayload.bridge.control.reference import (
    ReferenceError,
    StarReference,
    StepReference,
    TabulatedReference,
    pentagram_vertices,
    smoothstep,
    tabulate,
)
from quadpayload.sim.plant.model import hover, state_derivative
from quadpayload.sim.plant.state import ALPHA, BETA, PAYLOAD_POSITION, PAYLOAD_VELOCITY


class TestStep:
    def test_jumps_from_start_hover_to_target_hover(self, plant):
        ref = StepReference(plant, t_step_s=1.0)
        before, after = ref.sample(0.5), ref.sample(1.0)
        np.testing.assert_array_equal(before.x_d[PAYLOAD_POSITION], [0.0, 0.0, 0.0])
        np.testing.assert_array_equal(after.x_d[PAYLOAD_POSITION], [-1.0, 1.0, 1.0])
        h = hover(plant)
        np.testing.assert_allclose(after.u_d, h.u0)
        assert after.x_d[ALPHA] == pytest.approx(math.pi / 2)
        np.testing.assert_array_equal(np.delete(after.x_d, [0, 2, 4]), np.delete(h.x0, [0, 2, 4]))

    def test_non_finite_target_is_refused(self, plant):
        with pytest.raises(ReferenceError, match="target_m"):
            StepReference(plant, target_m=(0.0, math.nan, 1.0))


class TestSmoothstep:
    def test_goes_from_0_to_1_with_six_vanishing_derivatives_at_both_ends(self):
        s = smoothstep(6)
        assert s(0.0) == pytest.approx(0.0, abs=1e-15) and s(1.0) == pytest.approx(1.0)
        for k in range(1, 7):
            assert s.deriv(k)(0.0) == pytest.approx(0.0, abs=1e-9)
            assert s.deriv(k)(1.0) == pytest.approx(0.0, abs=1e-9)
        assert s.deriv(7)(0.0) != pytest.approx(0.0)

    def test_is_monotone(self):
        tau = np.linspace(0.0, 1.0, 1001)
        assert np.all(smoothstep(6).deriv()(tau) >= -1e-12)


class TestStarGeometry:
    def test_pentagram_has_five_equal_edges_closing_on_itself(self):
        pts = pentagram_vertices(np.array([0.0, 0.0, 1.0]), 1.0)
        edges = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        np.testing.assert_allclose(edges, 2 * math.sin(math.radians(72)))
        np.testing.assert_array_equal(pts[0], pts[-1])
        np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1]), 1.0)
        assert len({(round(p[0], 9), round(p[1], 9)) for p in pts[:-1]}) == 5

    def test_passes_each_vertex_at_rest_in_a_horizontal_plane(self, plant):
        ref = StarReference(plant, segment_s=3.0, hold_s=1.0)
        t_vertices = 1.0 + 3.0 * np.arange(6)
        x, _ = ref.sample_many(t_vertices)
        np.testing.assert_allclose(x[:, PAYLOAD_POSITION], ref.vertices_m, atol=1e-12)
        np.testing.assert_allclose(x[:, PAYLOAD_VELOCITY], 0.0, atol=1e-12)
        x_all, _ = ref.sample_many(np.linspace(0, ref.duration_s, 500))
        np.testing.assert_allclose(x_all[:, 4], 1.0, atol=1e-12)

    def test_too_fast_a_star_is_refused_with_advice(self, plant):
        with pytest.raises(ReferenceError, match="segment_s"):
            StarReference(plant, segment_s=1.0)


@pytest.fixture(scope="module")
def sampled(plant):
    ref = StarReference(plant, segment_s=3.0)
    t = np.arange(0.0, ref.duration_s, 1e-3)
    x, u = ref.sample_many(t)
    return ref, t, x, u


class TestStarFeasibility:
    def test_state_is_continuous_no_jumps(self, sampled):
        _, _, x, _ = sampled
        # A set-point jump would show as one large step; smooth motion as small steps
        # whose own changes are smaller still.
        assert np.max(np.abs(np.diff(x, axis=0))) < 5e-3
        assert np.max(np.abs(np.diff(x, n=2, axis=0))) < 2e-4

    def test_model_with_feedforward_reproduces_the_reference_derivative(self, plant, sampled):
        # Independent check of the flat map and the inverse dynamics: x_d' from finite
        # differences of x_d must equal the model's x' at (x_d, u_d).
        _, t, x, u = sampled
        dx_fd = np.gradient(x, t, axis=0)
        worst = 0.0
        for i in range(100, len(t) - 100, 37):
            model = state_derivative(plant, x[i], u[i])
            worst = max(worst, float(np.max(np.abs(model - dx_fd[i]))))
        assert worst < 5e-3

    def test_quad_is_above_the_payload_along_the_cable(self, plant, sampled):
        _, _, x, _ = sampled
        a, b = x[:, ALPHA], x[:, BETA]
        rho_z = np.sin(a) * np.cos(b)
        assert np.all(rho_z > 0.95)
        assert np.max(np.abs(a - math.pi / 2)) > 0.02  # the cable does swing on the star

    def test_feedforward_is_hover_at_rest_and_within_rotor_limits(self, plant, sampled):
        ref, _, _, u = sampled
        np.testing.assert_allclose(u[0], hover(plant).u0, rtol=1e-9)
        assert np.all(u > 0) and np.all(u < plant.omega_max_rad_s)
        assert ref.max_residual_m_s2() < 1e-2

    def test_tabulate_matches_single_samples(self, plant):
        ref = StarReference(plant, segment_s=3.0)
        t = np.array([0.0, 2.3, 7.7])
        x, u = tabulate(ref, t)
        for k, tk in enumerate(t):
            s = ref.sample(float(tk))
            np.testing.assert_allclose(s.x_d, x[k], atol=1e-12)
            np.testing.assert_allclose(s.u_d, u[k], atol=1e-9)


def test_tabulated_star_interpolates_the_exact_reference(plant):
    ref = StarReference(plant, segment_s=3.0)
    table = TabulatedReference.of(ref, rate_hz=1000.0)
    t = np.array([0.3, 2.2345, 5.0007, 9.9991, table.duration_s + 1.0])
    x, u = ref.sample_many(t)
    for k, tk in enumerate(t):
        s = table.sample(float(tk))
        np.testing.assert_allclose(s.x_d, x[k], atol=2e-5)
        # u_d carries the angular accelerations (sixth derivative of the path): its second
        # derivative reaches ~6e4 rad/s^3 at the tips, so lerp at 1 ms is good to ~0.01.
        np.testing.assert_allclose(s.u_d, u[k], atol=0.02)
    np.testing.assert_array_equal(table.initial_state, ref.initial_state)
