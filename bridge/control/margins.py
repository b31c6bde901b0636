"""Margin certificates of a gain as the law runs it, computed without the synthesis.

Everything here is built from the gain K, the airframe's linearization and the law's own
structure (its integrators, delay states and rotor observer, :func:`law_state_space`), never
from the LMI solution:

- :func:`closed_loop_matrix`: the loop of a plant (any payload mass, cable length, rotor time
  constant) with the law, and a loop delay as a high-order Pade approximant.
- :func:`largest_stable`: the largest value of a parameter (rotor time constant, delay) up
  to which the loop stays stable, by a sweep and bisection.
- :func:`disk_margins`: symmetric disk margins (Seiler, Packard and Gahinet 2020, skew
  sigma = 0) at the rotor inputs, loop-at-a-time and all at once, with the exact delay in the
  frequency response.

Disk margin: with ``L`` the loop transfer broken at the plant input (negative feedback) and
``S = (I + L)^-1``, the loop stays stable for every input perturbation
``f = (1 + delta / 2) / (1 - delta / 2)`` with ``|delta| < alpha``, where
``alpha = 1 / sup_w |S - I/2|`` (one channel: the diagonal entry; all channels at once,
independently: ``1 / sup_w mu(S - I/2)`` over diagonal complex delta, bounded here from
above by D-scaling, so the margin reported is a lower bound). The disk covers the gains
``[(1 - alpha/2) / (1 + alpha/2), (1 + alpha/2) / (1 - alpha/2)]`` and the phases
``+-2 atan(alpha / 2)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.signal

from quadpayload.bridge.control.augment import Augmentation
from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import N_INPUTS, N_STATES, N_TRACKING, PAYLOAD_POSITION


class MarginError(QuadPayloadError, ArithmeticError):
    """A margin cannot be computed (e.g. the nominal loop is unstable)."""


# ---------------------------------------------------------------------------- state space


@dataclass(frozen=True)
class StateSpace:
    """``x' = A x + B u, y = C x + D u``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def freq(self, omega_rad_s: float, delay_s: float = 0.0) -> np.ndarray:
        """Frequency response at j omega (times exp(-j omega delay))."""
        n = self.A.shape[0]
        G = self.D.astype(complex)
        if n:
            G = G + self.C @ np.linalg.solve(1j * omega_rad_s * np.eye(n) - self.A, self.B)
        return G * np.exp(-1j * omega_rad_s * delay_s)


def pade_delay(delay_s: float, order: int, channels: int) -> StateSpace:
    """State space of the [order/order] Pade approximant of exp(-s delay), per channel."""
    if delay_s <= 0 or order == 0:
        return StateSpace(
            np.zeros((0, 0)), np.zeros((0, channels)), np.zeros((channels, 0)), np.eye(channels)
        )
    # [N/N] Pade of exp(-x): c_k = (2N - k)! N! / ((2N)! k! (N - k)!), x = s delay
    c = [
        math.factorial(2 * order - k)
        * math.factorial(order)
        / (math.factorial(2 * order) * math.factorial(k) * math.factorial(order - k))
        * delay_s**k
        for k in range(order + 1)
    ]
    num = np.array([c[k] * (-1) ** k for k in range(order, -1, -1)])
    den = np.array([c[k] for k in range(order, -1, -1)])
    a, b, cc, d = scipy.signal.tf2ss(num / den[0], den / den[0])
    c = cc
    k = channels
    eye = np.eye(k)
    return StateSpace(
        np.kron(eye, a), np.kron(eye, b), np.kron(eye, c), np.kron(eye, np.atleast_2d(d))
    )


def plant_state_space(
    A16: np.ndarray, B16: np.ndarray, rotor_lag_s: float, *, measure_rotors: bool = False
) -> StateSpace:
    """The error plant from the command deviation v (at the rotors) to y = e (16).

    With a rotor lag the states are ``[e; e_w]`` (``e_w = u_d - omega``):
    ``e' = A e + B e_w``, ``e_w' = -(e_w + v) / tau``; without, ``e' = A e - B v``.
    ``measure_rotors`` appends e_w to the output (ESC telemetry).
    """
    if rotor_lag_s > 0:
        n = N_STATES + N_INPUTS
        A = np.zeros((n, n))
        A[:N_STATES, :N_STATES] = A16
        A[:N_STATES, N_STATES:] = B16
        A[N_STATES:, N_STATES:] = -np.eye(N_INPUTS) / rotor_lag_s
        B = np.zeros((n, N_INPUTS))
        B[N_STATES:] = -np.eye(N_INPUTS) / rotor_lag_s
        C = np.eye(n) if measure_rotors else np.eye(n)[:N_STATES]
    else:
        if measure_rotors:
            raise MarginError("no rotor states to measure without a rotor lag")
        A, B, C = A16.copy(), -B16, np.eye(N_STATES)
    return StateSpace(A, B, C, np.zeros((C.shape[0], N_INPUTS)))


def law_state_space(
    K: np.ndarray, aug: Augmentation, *, measure_rotors: bool = False
) -> StateSpace:
    """The law as a linear system from the state error e (16; plus e_w measured) to du.

    Its states are the integrals of the payload position error (3), the delay states xi
    (4, when the model has a delay: ``xi' = (2/h)(du - xi)``) and, without ESC telemetry,
    the rotor observer ``e_w_hat' = -(e_w_hat + du_h) / tau`` with ``du_h = 2 xi - du``
    (``du`` without a delay): exactly what :class:`.augmented_law.AugmentedLaw` runs.
    """
    K = np.asarray(K, dtype=float)
    names = aug.state_names()
    if K.shape != (N_INPUTS, len(names)):
        raise MarginError(f"K must be 4 x {len(names)} for this model, got {K.shape}")
    Kx, Ki = K[:, :N_STATES], K[:, N_STATES:N_TRACKING]
    col = N_TRACKING
    Kw = Kxi = None
    if aug.has_rotors:
        Kw, col = K[:, col : col + N_INPUTS], col + N_INPUTS
    if aug.has_delay:
        Kxi = K[:, col : col + N_INPUTS]
    # controller states: [i (3); xi (4)?; e_w_hat (4)? (observer only)]
    blocks = [("i", 3)]
    if Kxi is not None:
        blocks.append(("xi", N_INPUTS))
    observe = Kw is not None and not measure_rotors
    if observe:
        blocks.append(("w", N_INPUTS))
    off, o = {}, 0
    for name, size in blocks:
        off[name] = slice(o, o + size)
        o += size
    nc = o
    ny = N_STATES + (N_INPUTS if measure_rotors else 0)
    Cc = np.zeros((N_INPUTS, nc))
    Dc = np.zeros((N_INPUTS, ny))
    Cc[:, off["i"]] = Ki
    Dc[:, :N_STATES] = Kx
    if Kxi is not None:
        Cc[:, off["xi"]] = Kxi
    if observe:
        Cc[:, off["w"]] = Kw
    elif measure_rotors:
        Dc[:, N_STATES:] = Kw
    Ac = np.zeros((nc, nc))
    Bc = np.zeros((nc, ny))
    F = np.zeros((3, ny))
    F[range(3), list(PAYLOAD_POSITION)] = 1.0
    Bc[off["i"]] = F
    if Kxi is not None:
        c = 2.0 / aug.model_delay_s
        Ac[off["xi"]] += c * Cc
        Ac[off["xi"], off["xi"]] -= c * np.eye(N_INPUTS)
        Bc[off["xi"]] += c * Dc
    if observe:
        it = 1.0 / aug.rotor_lag_s
        s_w = off["w"]
        Ac[s_w, s_w] -= it * np.eye(N_INPUTS)
        # du_h = 2 xi - du (delay) or du
        if Kxi is not None:
            Ac[s_w, off["xi"]] -= 2.0 * it * np.eye(N_INPUTS)
            Ac[s_w] += it * Cc
            Bc[s_w] += it * Dc
        else:
            Ac[s_w] -= it * Cc
            Bc[s_w] -= it * Dc
    return StateSpace(Ac, Bc, Cc, Dc)


def series(first: StateSpace, second: StateSpace) -> StateSpace:
    """``second(first(u))``."""
    n1, n2 = first.A.shape[0], second.A.shape[0]
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1] = first.A
    A[n1:, :n1] = second.B @ first.C
    A[n1:, n1:] = second.A
    B = np.vstack([first.B, second.B @ first.D])
    C = np.hstack([second.D @ first.C, second.C])
    return StateSpace(A, B, C, second.D @ first.D)


def feedback_matrix(plant: StateSpace, law: StateSpace) -> np.ndarray:
    """Closed-loop matrix of ``u = law(y)``, ``y = plant(u)`` (plant strictly proper)."""
    if np.any(plant.D):
        raise MarginError("the plant must be strictly proper")
    n_p, n_c = plant.A.shape[0], law.A.shape[0]
    A = np.zeros((n_p + n_c, n_p + n_c))
    A[:n_p, :n_p] = plant.A + plant.B @ law.D @ plant.C
    A[:n_p, n_p:] = plant.B @ law.C
    A[n_p:, :n_p] = law.B @ plant.C
    A[n_p:, n_p:] = law.A
    return A


def closed_loop_matrix(
    A16: np.ndarray,
    B16: np.ndarray,
    K: np.ndarray,
    aug: Augmentation,
    *,
    rotor_lag_s: float,
    delay_s: float,
    pade_order: int = 6,
    measure_rotors: bool = False,
) -> np.ndarray:
    """The law (designed for ``aug``) on a plant with its own rotor lag and total delay.

    ``delay_s`` is the whole delay between the law's state sample and the rotors (loop
    delay plus the hold's half period), as a [pade_order/pade_order] Pade approximant.
    """
    plant = plant_state_space(A16, B16, rotor_lag_s, measure_rotors=measure_rotors)
    plant = series(pade_delay(delay_s, pade_order, N_INPUTS), plant)
    return feedback_matrix(plant, law_state_space(K, aug, measure_rotors=measure_rotors))


def spectral_abscissa(A: np.ndarray) -> float:
    return float(np.max(np.linalg.eigvals(A).real))


def largest_stable(
    is_stable: Callable[[float], bool], grid: Sequence[float], rtol: float = 1e-3
) -> tuple[float, bool]:
    """Largest p with ``is_stable`` on the whole sweep up to p: (p, capped).

    The grid is swept in order; between the last stable and the first unstable point the
    boundary is bisected to ``rtol``. ``capped`` is True when the whole grid is stable
    (then p is its last point, a lower bound). Raises if the first point is unstable.
    """
    grid = list(grid)
    if not is_stable(grid[0]):
        raise MarginError(f"the loop is unstable already at {grid[0]:g}")
    lo = grid[0]
    for p in grid[1:]:
        if not is_stable(p):
            hi = p
            while hi - lo > rtol * hi:
                mid = 0.5 * (lo + hi)
                if is_stable(mid):
                    lo = mid
                else:
                    hi = mid
            return lo, False
        lo = p
    return lo, True


# ---------------------------------------------------------------------------- disk margins


def disk_from_alpha(alpha: float) -> tuple[float, float]:
    """(gain margin dB, phase margin deg) of a symmetric disk of size alpha."""
    if alpha >= 2.0:
        return math.inf, 90.0
    gm = (1 + alpha / 2) / (1 - alpha / 2)
    return 20.0 * math.log10(gm), math.degrees(2.0 * math.atan(alpha / 2))


def mu_upper(M: np.ndarray) -> float:
    """Upper bound of mu(M) over diagonal complex perturbations: min_D sigma(D M D^-1).

    Starts from the Perron scaling of |M| and improves it with a local search; any
    positive D gives a valid bound.
    """
    n = M.shape[0]
    if n == 1:
        return float(abs(M[0, 0]))
    A = np.abs(M) + 1e-300
    w, V = np.linalg.eig(A)
    k = int(np.argmax(w.real))
    x = np.abs(V[:, k].real) + 1e-12
    wl, Vl = np.linalg.eig(A.T)
    y = np.abs(Vl[:, int(np.argmax(wl.real))].real) + 1e-12
    d0 = np.log(np.sqrt(y / x))

    def f(logd: np.ndarray) -> float:
        d = np.exp(np.concatenate([[0.0], logd]))
        return float(np.linalg.norm((d[:, None] * M) / d[None, :], 2))

    start = d0[1:] - d0[0]
    best = min(f(start), f(np.zeros(n - 1)))
    res = scipy.optimize.minimize(
        f, start, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-7, "maxiter": 400}
    )
    return float(min(best, res.fun))


@dataclass(frozen=True)
class DiskMargins:
    """Disk margins at the rotor inputs.

    Attributes
    ----------
    loop_alpha
        Disk size per rotor input, loop-at-a-time (4).
    all_alpha
        Disk size for simultaneous independent perturbations of all inputs (lower bound).
    peak_rad_s
        Frequencies of the worst points (per loop, and all at once).
    """

    loop_alpha: tuple[float, ...]
    all_alpha: float
    peak_rad_s: tuple[float, ...]
    all_peak_rad_s: float

    @property
    def loop_gain_db(self) -> tuple[float, ...]:
        return tuple(disk_from_alpha(a)[0] for a in self.loop_alpha)

    @property
    def loop_phase_deg(self) -> tuple[float, ...]:
        return tuple(disk_from_alpha(a)[1] for a in self.loop_alpha)

    @property
    def all_gain_db(self) -> float:
        return disk_from_alpha(self.all_alpha)[0]

    @property
    def all_phase_deg(self) -> float:
        return disk_from_alpha(self.all_alpha)[1]


def input_sensitivity(loop: Callable[[float], np.ndarray], omega: float) -> np.ndarray:
    """S = (I + L)^-1 with L the loop (negative feedback) at the inputs."""
    for w in (omega, omega * (1 + 1e-7)):  # off an open-loop pole on the axis
        try:
            L = loop(w)
            return np.linalg.inv(np.eye(L.shape[0]) + L)
        except np.linalg.LinAlgError:
            continue
    raise MarginError(f"the loop transfer cannot be evaluated at {omega:g} rad/s")


def disk_margins(
    loop: Callable[[float], np.ndarray],
    *,
    omegas: np.ndarray | None = None,
    extra_rad_s: Sequence[float] = (),
) -> DiskMargins:
    """Disk margins of the loop ``L(j w)`` (negative feedback, closed loop assumed stable).

    The sup over frequency is taken on a log grid (1e-3 .. 1e4 rad/s, plus ``extra_rad_s``,
    e.g. the closed-loop poles' frequencies) and refined around each maximum.
    """
    if omegas is None:
        omegas = np.logspace(-3, 4, 600)
    omegas = np.unique(np.concatenate([omegas, [w for w in extra_rad_s if 1e-3 <= w <= 1e4]]))
    Ms = [input_sensitivity(loop, w) for w in omegas]
    n = Ms[0].shape[0]
    Ms = [S - 0.5 * np.eye(n) for S in Ms]
    loop_alpha, peaks = [], []
    for i in range(n):
        vals = np.array([abs(M[i, i]) for M in Ms])
        w_pk, v_pk = _refine(
            lambda w, i=i: abs(input_sensitivity(loop, w)[i, i] - 0.5), omegas, vals
        )
        loop_alpha.append(1.0 / v_pk)
        peaks.append(w_pk)
    # all at once: D-scaled bound, cheap Perron pass first, refined near the top few
    rough = np.array([_perron(M) for M in Ms])
    top = np.argsort(rough)[-5:]
    best_w, best_v = 0.0, 0.0
    for k in top:
        v = mu_upper(Ms[k])
        if v > best_v:
            best_w, best_v = float(omegas[k]), v
    w_pk, v_pk = _refine(
        lambda w: mu_upper(input_sensitivity(loop, w) - 0.5 * np.eye(n)),
        omegas,
        np.array([best_v if w == best_w else 0 for w in omegas]),
    )
    v_all = max(v_pk, best_v)
    return DiskMargins(
        tuple(loop_alpha), 1.0 / v_all, tuple(peaks), w_pk if v_pk >= best_v else best_w
    )


def _perron(M: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(np.abs(M)))))


def _refine(
    f: Callable[[float], float], omegas: np.ndarray, vals: np.ndarray
) -> tuple[float, float]:
    k = int(np.argmax(vals))
    lo = math.log(omegas[max(k - 1, 0)])
    hi = math.log(omegas[min(k + 1, len(omegas) - 1)])
    best_w, best_v = float(omegas[k]), float(vals[k])
    if hi > lo:
        res = scipy.optimize.minimize_scalar(
            lambda lw: -f(math.exp(lw)), bounds=(lo, hi), method="bounded", options={"xatol": 1e-6}
        )
        if -res.fun > best_v:
            best_w, best_v = math.exp(res.x), float(-res.fun)
    return best_w, best_v


def law_loop(
    A16: np.ndarray,
    B16: np.ndarray,
    K: np.ndarray,
    aug: Augmentation,
    *,
    rotor_lag_s: float,
    delay_s: float,
    measure_rotors: bool = False,
) -> Callable[[float], np.ndarray]:
    """``L(j w) = -C(j w) P(j w) exp(-j w delay)`` broken at the rotor commands."""
    plant = plant_state_space(A16, B16, rotor_lag_s, measure_rotors=measure_rotors)
    law = law_state_space(K, aug, measure_rotors=measure_rotors)

    def L(w: float) -> np.ndarray:
        return -law.freq(w) @ plant.freq(w, delay_s)

    return L
