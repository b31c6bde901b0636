"""The hover linearization against the paper's A.4 and A.5 (true positions, PAPER_NOTES.md)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from quadpayload.sim.plant.model import linearize, state_derivative

# 1-based (row, column) -> value as printed in the paper (two significant figures).
PAPER_A = {
    (1, 2): 1.0,
    (3, 4): 1.0,
    (5, 6): 1.0,
    (7, 8): 1.0,
    (9, 10): 1.0,
    (11, 12): 1.0,
    (13, 14): 1.0,
    (15, 16): 1.0,
    (2, 9): -9.8,
    (4, 7): 9.8,
    (8, 7): -21.0,
    (8, 11): -21.0,
    (10, 9): -21.0,
    (10, 13): -21.0,
}
PAPER_B = {
    (6, 1): 7.0e-3,
    (6, 2): 7.0e-3,
    (6, 3): 7.0e-3,
    (6, 4): 7.0e-3,
    (8, 1): 5.8e-4,
    (8, 3): -5.8e-4,
    (10, 2): -5.8e-4,
    (10, 4): 5.8e-4,
    (12, 2): 0.31,
    (12, 4): -0.31,
    (14, 1): -0.25,
    (14, 3): 0.25,
    (16, 1): 5.9e-3,
    (16, 2): -5.9e-3,
    (16, 3): 5.9e-3,
    (16, 4): -5.9e-3,
}


def _two_significant(v: float) -> float:
    return float(f"{v:.2g}")


@pytest.fixture(scope="module")
def lin(plant):
    return linearize(plant)


@pytest.mark.parametrize("matrix, paper", [("A", PAPER_A), ("B", PAPER_B)])
def test_every_nonzero_entry_matches_the_paper_to_two_significant_figures(lin, matrix, paper):
    M = getattr(lin, matrix)
    for (i, j), printed in paper.items():
        assert _two_significant(M[i - 1, j - 1]) == printed, f"{matrix}[{i},{j}]"


@pytest.mark.parametrize("matrix, paper", [("A", PAPER_A), ("B", PAPER_B)])
def test_entries_the_paper_prints_as_zero_or_noise_are_exactly_zero(lin, matrix, paper):
    M = getattr(lin, matrix)
    mask = np.ones(M.shape, dtype=bool)
    for i, j in paper:
        mask[i - 1, j - 1] = False
    assert np.count_nonzero(M[mask]) == 0


def test_cable_angle_gain_is_total_weight_over_quad_mass_and_length(lin, airframe):
    af = airframe
    expected = -af.total_mass_kg * af.gravity_m_s2 / (af.quad_mass_kg * af.cable_length_m)
    assert lin.A[7, 6] == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(-21.38, abs=0.01)


def test_linearization_matches_finite_differences_of_the_nonlinear_model(plant, lin):
    f0 = state_derivative(plant, lin.x0, lin.u0)
    A_fd = np.empty((16, 16))
    B_fd = np.empty((16, 4))
    for j in range(16):
        h = 1e-6
        dx = np.zeros(16)
        dx[j] = h
        A_fd[:, j] = (
            state_derivative(plant, lin.x0 + dx, lin.u0)
            - state_derivative(plant, lin.x0 - dx, lin.u0)
        ) / (2 * h)
    for j in range(4):
        h = 1e-3
        du = np.zeros(4)
        du[j] = h
        B_fd[:, j] = (
            state_derivative(plant, lin.x0, lin.u0 + du)
            - state_derivative(plant, lin.x0, lin.u0 - du)
        ) / (2 * h)
    assert np.max(np.abs(f0)) < 1e-12
    np.testing.assert_allclose(A_fd, lin.A, atol=1e-6)
    np.testing.assert_allclose(B_fd, lin.B, atol=1e-9)


def test_cli_prints_the_linearization_as_json():
    out = subprocess.run(
        [sys.executable, "-m", "quadpayload.bridge.cli", "linearize", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    data = json.loads(out.stdout)
    assert list(data) == ["x0", "u0", "A", "B"]
    assert np.shape(data["A"]) == (16, 16) and np.shape(data["B"]) == (16, 4)
    assert len(data["x0"]) == 16 and len(data["u0"]) == 4
    assert data["A"][1][8] == pytest.approx(-9.8, rel=1e-6)


def test_cli_reports_a_broken_params_file_in_one_line(tmp_path):
    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tQP_MASS_PAY\tabc\t9\n")
    out = subprocess.run(
        [sys.executable, "-m", "quadpayload.bridge.cli", "linearize", "--params", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert f"{bad}:1: QP_MASS_PAY" in out.stderr
