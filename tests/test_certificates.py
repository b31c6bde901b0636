"""The certificates against textbook closed forms: H2 and H-infinity norms of first- and
second-order systems, the ellipsoid's support function, and the scalar full-information H2
and H-infinity optima (Riccati equations solved by hand).

Every design's certificate (tests/test_synthesis.py) rests on these functions; here they
meet answers that owe nothing to them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadpayload.bridge.control import certificates as cert


def first_order(a: float, b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """G(s) = b / (s + a): H2 = |b| / sqrt(2 a), H-inf = |b| / a (at s = 0)."""
    return np.array([[-a]]), np.array([[b]]), np.array([[1.0]])


def second_order(wn: float, zeta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2) in companion form."""
    A = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]])
    return A, np.array([[0.0], [wn**2]]), np.array([[1.0, 0.0]])


def second_order_peak(zeta: float) -> float:
    """|G|'s maximum: the resonance 1 / (2 zeta sqrt(1 - zeta^2)) below zeta = 1/sqrt 2,
    else the static gain 1."""
    return 1.0 / (2.0 * zeta * math.sqrt(1.0 - zeta**2)) if zeta < 1.0 / math.sqrt(2.0) else 1.0


@pytest.mark.parametrize(("a", "b"), [(1.0, 1.0), (0.05, 3.0), (40.0, -2.0)])
def test_first_order_norms(a, b):
    A, B, C = first_order(a, b)
    assert cert.h2_norm(A, B, C) == pytest.approx(abs(b) / math.sqrt(2.0 * a), rel=1e-12)
    assert cert.hinf_norm(A, B, C) == pytest.approx(abs(b) / a, rel=1e-8)


@pytest.mark.parametrize("wn", [0.5, 3.0, 80.0])
@pytest.mark.parametrize("zeta", [0.01, 0.2, 0.7, 2.0])
def test_second_order_norms(wn, zeta):
    A, B, C = second_order(wn, zeta)
    assert cert.h2_norm(A, B, C) == pytest.approx(math.sqrt(wn / (4.0 * zeta)), rel=1e-9)
    # zeta = 0.01: a peak of 50 at wn, 2 % wide: the bisection must bracket it, not a sweep
    assert cert.hinf_norm(A, B, C) == pytest.approx(second_order_peak(zeta), rel=1e-7)


def test_two_real_poles_in_series():
    # G = 1 / ((s + 1)(s + 2)): g(t) = e^-t - e^-2t, so ||G||_2^2 = 1/2 - 2/3 + 1/4 = 1/12;
    # |G(j w)| falls monotonically from G(0) = 1/2.
    A = np.array([[-1.0, 1.0], [0.0, -2.0]])
    B, C = np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])
    assert cert.h2_norm(A, B, C) == pytest.approx(math.sqrt(1.0 / 12.0), rel=1e-12)
    assert cert.hinf_norm(A, B, C) == pytest.approx(0.5, rel=1e-8)


def test_a_block_diagonal_system_adds_in_h2_and_takes_the_worst_in_hinf():
    blocks = [first_order(1.0, 2.0), second_order(5.0, 0.1), first_order(0.2, 0.3)]
    n = sum(b[0].shape[0] for b in blocks)
    A, B, C = np.zeros((n, n)), np.zeros((n, 3)), np.zeros((3, n))
    i = 0
    for k, (a, b, c) in enumerate(blocks):
        m = a.shape[0]
        A[i : i + m, i : i + m], B[i : i + m, k : k + 1], C[k : k + 1, i : i + m] = a, b, c
        i += m
    h2 = [2.0 / math.sqrt(2.0), math.sqrt(5.0 / 0.4), 0.3 / math.sqrt(0.4)]
    hinf = [2.0, second_order_peak(0.1), 1.5]
    assert cert.h2_norm(A, B, C) == pytest.approx(math.hypot(*h2), rel=1e-9)
    assert cert.hinf_norm(A, B, C) == pytest.approx(max(hinf), rel=1e-7)


def test_a_system_with_no_output_has_zero_norms():
    A, B, _ = second_order(2.0, 0.3)
    C = np.zeros((1, 2))
    assert cert.h2_norm(A, B, C) == 0.0 and cert.hinf_norm(A, B, C) == 0.0


@pytest.mark.parametrize("norm", [cert.h2_norm, cert.hinf_norm])
def test_an_unstable_or_marginal_loop_is_refused_not_measured(norm):
    with pytest.raises(cert.CertificateError, match="not Hurwitz"):
        norm(*first_order(-0.1, 1.0))
    with pytest.raises(cert.CertificateError, match="not Hurwitz"):
        norm(*second_order(1.0, 0.0))  # undamped: an infinite peak


def test_ellipsoid_support_is_the_semi_axis_along_c():
    # {x : x1^2 / 4 + x2^2 / 9 <= alpha}: semi-axes 2 sqrt(alpha), 3 sqrt(alpha)
    X = np.diag([4.0, 9.0])
    assert cert.ellipsoid_support(np.array([1.0, 0.0]), X) == pytest.approx(2.0)
    assert cert.ellipsoid_support(np.array([0.0, 1.0]), X, alpha=4.0) == pytest.approx(6.0)
    # A rotated ellipsoid: the support of c is sqrt(c X c') (Cauchy-Schwarz in the X metric);
    # the point x* = X c' / sqrt(c X c') is on the boundary and reaches it.
    R = np.array([[math.cos(0.4), -math.sin(0.4)], [math.sin(0.4), math.cos(0.4)]])
    Xr, c = R @ X @ R.T, np.array([0.3, -1.2])
    x_star = Xr @ c / math.sqrt(c @ Xr @ c)
    assert cert.ellipsoid_level(x_star, Xr) == pytest.approx(1.0)
    assert cert.ellipsoid_support(c, Xr) == pytest.approx(abs(c @ x_star))


def _scalar_plant(a: float):
    """x' = a x + b1 w + b2 u, z = (c x, d u)."""
    b1, b2, c, d = 0.7, 1.3, 2.0, 0.4
    mats = (np.array([[a]]), np.array([[b1]]), np.array([[b2]]),
            np.array([[c], [0.0]]), np.array([[0.0], [d]]))  # fmt: skip
    return mats, (b1, b2, c, d)


@pytest.mark.parametrize("a", [-2.0, -0.5, 0.0, 1.0])
def test_scalar_h2_optimum_solves_the_riccati_equation_by_hand(a):
    mats, (b1, b2, c, d) = _scalar_plant(a)
    # 2 a P - P^2 b2^2 / d^2 + c^2 = 0, the positive root; F = -b2 P / d^2
    P = d**2 / b2**2 * (a + math.sqrt(a**2 + b2**2 * c**2 / d**2))
    F, optimum = cert.h2_riccati_optimum(*mats)
    assert optimum == pytest.approx(b1 * math.sqrt(P), rel=1e-10)
    assert F[0, 0] == pytest.approx(-b2 * P / d**2, rel=1e-10)


@pytest.mark.parametrize("a", [-2.0, -0.5, 1.0])
def test_scalar_hinf_optimum_is_the_closed_form_gamma(a):
    mats, (b1, b2, c, d) = _scalar_plant(a)
    # P^2 (b1^2 / g^2 - b2^2 / d^2) + 2 a P + c^2 = 0 has a stabilizing P >= 0 for every
    # g > b1 d / b2 and, for a stable plant (a < 0), down to g where its discriminant
    # a^2 - (b1^2 / g^2 - b2^2 / d^2) c^2 vanishes.
    expected = b1 / math.sqrt(a**2 / c**2 + b2**2 / d**2) if a < 0 else b1 * d / b2
    assert cert.hinf_riccati_gamma(*mats, rtol=1e-9) == pytest.approx(expected, rel=1e-6)
    assert cert.hinf_riccati_feasible(*mats, expected * 1.01)
    assert not cert.hinf_riccati_feasible(*mats, expected * 0.99)
