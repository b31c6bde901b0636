"""Independent checks of a state-feedback design, computed without the LMI solution.

Everything here uses the standard form ``x' = A x + B1 w + B2 u``, ``z = C x + D u`` with
``u = F x`` (closed loop ``A + B2 F``). For eq. (10) ``B2 = -Bu`` and ``F = K``.

- :func:`h2_norm`: controllability Gramian (Lyapunov equation).
- :func:`hinf_norm`: bisection on the Hamiltonian's imaginary-axis eigenvalues.
- :func:`ellipsoid_support`: exact max of |c x| over {x : x' X^-1 x <= alpha}.
- :func:`h2_riccati_optimum`, :func:`hinf_riccati_feasible`, :func:`hinf_riccati_gamma`: the
  full-information optima from the Riccati equations, to compare the LMI designs with.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from quadpayload.firmware_params import QuadPayloadError


class CertificateError(QuadPayloadError, ArithmeticError):
    """A check could not be carried out (e.g. the closed loop is not Hurwitz)."""


def spectral_abscissa(A: np.ndarray) -> float:
    """Largest real part of the eigenvalues of A."""
    return float(np.max(np.linalg.eigvals(A).real))


def is_hurwitz(A: np.ndarray, margin: float = 0.0) -> bool:
    """Whether every eigenvalue of A has real part < -margin."""
    return spectral_abscissa(A) < -margin


def h2_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> float:
    """||C (sI - A)^-1 B||_2 from the controllability Gramian W: sqrt(trace(C W C')).

    Raises
    ------
    CertificateError
        If A is not Hurwitz (the H2 norm is infinite).
    """
    if not is_hurwitz(A):
        raise CertificateError(
            f"the closed loop is not Hurwitz (spectral abscissa {spectral_abscissa(A):.3g}): "
            "its H2 norm is infinite"
        )
    W = sla.solve_continuous_lyapunov(A, -B @ B.T)
    W = 0.5 * (W + W.T)
    return float(np.sqrt(max(np.trace(C @ W @ C.T), 0.0)))


def sigma_max(A: np.ndarray, B: np.ndarray, C: np.ndarray, omega_rad_s: float) -> float:
    """Largest singular value of C (j omega I - A)^-1 B."""
    n = A.shape[0]
    G = C @ np.linalg.solve(1j * omega_rad_s * np.eye(n) - A, B)
    return float(np.linalg.norm(G, 2))


def _has_imaginary_eigenvalue(H: np.ndarray, tol: float) -> bool:
    ev = np.linalg.eigvals(H)
    return bool(np.any(np.abs(ev.real) <= tol * (1.0 + np.abs(ev))))


def hinf_norm(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, *, rtol: float = 1e-9, max_iter: int = 200
) -> float:
    """||C (sI - A)^-1 B||_inf by bisection on the Hamiltonian (strictly proper systems).

    gamma > ||G||_inf exactly when H(gamma) = [[A, B B' / gamma^2], [-C' C, -A']] has no
    eigenvalue on the imaginary axis (A Hurwitz). The lower bound starts from a frequency
    sweep (including the eigenvalues' imaginary parts), so the bisection brackets the peak.

    Raises
    ------
    CertificateError
        If A is not Hurwitz.
    """
    if not is_hurwitz(A):
        raise CertificateError(
            f"the closed loop is not Hurwitz (spectral abscissa {spectral_abscissa(A):.3g}): "
            "its H-infinity norm is infinite"
        )
    ev = np.linalg.eigvals(A)
    freqs = np.concatenate([[0.0], np.abs(ev.imag), np.abs(ev), np.logspace(-3, 4, 60)])
    lo = max(sigma_max(A, B, C, w) for w in freqs)
    if lo == 0.0:
        return 0.0
    BB = B @ B.T
    CC = C.T @ C
    n = A.shape[0]

    def bad(gamma: float) -> bool:  # gamma <= ||G||_inf
        H = np.block([[A, BB / gamma**2], [-CC, -A.T]])
        return _has_imaginary_eigenvalue(H, 1e-9)

    hi = 2.0 * lo
    for _ in range(60):
        if not bad(hi):
            break
        lo, hi = hi, 2.0 * hi
    else:  # pragma: no cover - a Hurwitz A has a finite norm
        raise CertificateError("H-infinity bisection did not find an upper bound")
    for _ in range(max_iter):
        if hi - lo <= rtol * hi:
            break
        mid = 0.5 * (lo + hi)
        if bad(mid):
            lo = mid
        else:
            hi = mid
    del n
    return float(hi)


def ellipsoid_support(c: np.ndarray, X: np.ndarray, alpha: float = 1.0) -> float:
    """max |c x| over the ellipsoid {x : x' X^-1 x <= alpha}: sqrt(alpha c X c')."""
    c = np.atleast_2d(c)
    return np.sqrt(alpha * np.einsum("ij,jk,ik->i", c, X, c)).squeeze()[()]


def ellipsoid_level(x: np.ndarray, X: np.ndarray) -> float:
    """x' X^-1 x (the ellipsoid level of x)."""
    return float(x @ np.linalg.solve(X, x))


def lyapunov_decrease(Acl: np.ndarray, X: np.ndarray) -> float:
    """Largest eigenvalue of Acl X + X Acl' (negative: the ellipsoid is invariant)."""
    M = Acl @ X + X @ Acl.T
    return float(np.max(np.linalg.eigvalsh(0.5 * (M + M.T))))


def h2_riccati_optimum(
    A: np.ndarray, B1: np.ndarray, B2: np.ndarray, C: np.ndarray, D: np.ndarray
) -> tuple[np.ndarray, float]:
    """Full-information H2 optimum: the gain F (u = F x) and the optimal ||T_zw||_2.

    Solves A'P + PA - (PB2 + S) R^-1 (B2'P + S') + C'C = 0 with R = D'D, S = C'D.

    Raises
    ------
    CertificateError
        If D'D is singular or the Riccati equation has no stabilizing solution.
    """
    R = D.T @ D
    if np.linalg.matrix_rank(R) < R.shape[0]:
        raise CertificateError("D'D is singular: every input needs a positive weight")
    try:
        P = sla.solve_continuous_are(A, B2, C.T @ C, R, s=C.T @ D)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise CertificateError(
            f"the H2 Riccati equation has no stabilizing solution: {exc}"
        ) from None
    F = -np.linalg.solve(R, B2.T @ P + D.T @ C)
    return F, float(np.sqrt(np.trace(B1.T @ P @ B1)))


def hinf_riccati_feasible(
    A: np.ndarray, B1: np.ndarray, B2: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float
) -> bool:
    """Whether a state feedback with ||T_zw||_inf < gamma exists (full information).

    For D'C = 0 and D'D > 0 it exists iff the Riccati equation
    A'P + PA + P (B1 B1' / gamma^2 - B2 (D'D)^-1 B2') P + C'C = 0 has a stabilizing solution
    P >= 0, i.e. the Hamiltonian has no imaginary-axis eigenvalue and its stable subspace
    gives P >= 0.
    """
    if not np.allclose(D.T @ C, 0.0):
        raise CertificateError("hinf_riccati_feasible needs D'C = 0 (separate weight rows)")
    R = D.T @ D
    n = A.shape[0]
    G = B1 @ B1.T / gamma**2 - B2 @ np.linalg.solve(R, B2.T)
    H = np.block([[A, G], [-C.T @ C, -A.T]])
    ev = np.linalg.eigvals(H)
    if np.any(np.abs(ev.real) <= 1e-9 * (1.0 + np.abs(ev))):
        return False  # imaginary-axis eigenvalue: no stabilizing solution
    try:
        _, Z, sdim = sla.schur(H, output="real", sort="lhp")
    except np.linalg.LinAlgError:  # eigenvalues too close to the axis to be ordered
        return False
    if sdim != n:
        return False
    X1, X2 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(X1) > 1e12:
        return False
    P = np.linalg.solve(X1.T, X2.T).T
    P = 0.5 * (P + P.T)
    return bool(np.min(np.linalg.eigvalsh(P)) >= -1e-9 * max(1.0, np.max(np.abs(P))))


def hinf_riccati_gamma(
    A: np.ndarray,
    B1: np.ndarray,
    B2: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    *,
    rtol: float = 1e-6,
    hi: float = 1e6,
) -> float:
    """Infimum gamma* of the full-information H-infinity problem by bisection.

    Raises
    ------
    CertificateError
        If even ``hi`` is not achievable.
    """
    if not hinf_riccati_feasible(A, B1, B2, C, D, hi):
        raise CertificateError(f"no state feedback achieves H-infinity norm {hi:g}")
    lo = 0.0
    for _ in range(200):
        if hi - lo <= rtol * hi:
            break
        mid = 0.5 * (lo + hi) if lo > 0 else hi / 10.0
        if hinf_riccati_feasible(A, B1, B2, C, D, mid):
            hi = mid
        else:
            lo = mid
    return float(hi)
