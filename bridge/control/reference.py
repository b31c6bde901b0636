"""References for the tracking law: desired state x_d(t) (16) and feed-forward u_d(t) (4).

Two references are provided:

* :class:`StepReference` -- the paper's Section 4 step: the desired payload position jumps
  from ``start_m`` to ``target_m`` (paper frame, z up) with the vehicle in hover at the new
  point and the hover rotor speeds as feed-forward. The jump is intended: it is the test.
* :class:`StarReference` -- a five-pointed star (pentagram) in a horizontal plane, flown
  rest-to-rest along its five edges with a degree-13 time scaling whose first six
  derivatives vanish at each vertex, so the payload path is C^6 in time. The rest of the
  state follows from the payload acceleration by differential flatness (cable along the
  tension, quad above the payload on the cable, thrust along the net force on the quad),
  and u_d from the plant model by inverse dynamics, so the reference is dynamically
  feasible rather than a sequence of set-points.

Both satisfy the :class:`Reference` protocol, ``sample(t_s) -> ReferenceSample``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.polynomial import Polynomial

from quadpayload.firmware_params import ModelError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.model import Plant, hover
from quadpayload.sim.plant.state import (
    CABLE_ANGLES,
    CABLE_RATES,
    N_COORDINATES,
    N_INPUTS,
    N_STATES,
    PAYLOAD_POSITION,
    PAYLOAD_VELOCITY,
    PSI,
    Q_ALPHA,
    Q_BETA,
    Q_PAYLOAD_POSITION,
    Q_PHI,
    Q_THETA,
    TILT,
    TILT_RATES,
)

#: The flat map's angles (alpha, beta, phi, theta) in the state and in q.
_SWING_TILT = np.concatenate([CABLE_ANGLES, TILT])
_SWING_TILT_RATES = np.concatenate([CABLE_RATES, TILT_RATES])
_Q_SWING_TILT = np.array([Q_ALPHA, Q_BETA, Q_PHI, Q_THETA])

#: Derivatives of the time scaling that vanish at each vertex (C^6 junctions).
SMOOTHNESS_ORDER = 6
#: Central-difference step for the cable and attitude rates, s (error ~ h^4, roundoff ~1e-10).
_FD_STEP_S = 2e-3


class ReferenceError(ModelError):
    """A reference was asked for something it cannot give (bad geometry, infeasible speed)."""


@dataclass(frozen=True)
class ReferenceSample:
    """One sample of a reference.

    Attributes
    ----------
    x_d
        Desired state (16, paper order, SI units).
    u_d
        Feed-forward rotor speeds, rad/s (4, model rotor order).
    """

    x_d: np.ndarray
    u_d: np.ndarray


class Reference(Protocol):
    """What the law and the closed-loop simulator need from a reference."""

    @property
    def duration_s(self) -> float:
        """Length of the interesting part, s (the reference holds its last value after)."""
        ...

    def sample(self, t_s: float) -> ReferenceSample:
        """Desired state and feed-forward at time ``t_s`` (s)."""
        ...


def _position_vector(p: tuple[float, float, float] | np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(p, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ReferenceError(f"{what} must be three finite numbers (m), got {p!r}")
    return v


@dataclass(frozen=True)
class StepReference:
    """Hover at ``start_m`` until ``t_step_s``, then hover at ``target_m`` (a set-point jump).

    Parameters
    ----------
    plant
        The plant (for the hover rotor speeds).
    target_m
        Payload target, m, paper frame (default the paper's (-1, 1, 1)).
    start_m
        Payload start, m.
    t_step_s
        Time of the jump, s (0: the target is the reference from the start).
    duration_s
        Nominal length of the test, s.
    """

    plant: Plant
    target_m: tuple[float, float, float] = (-1.0, 1.0, 1.0)
    start_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    t_step_s: float = 0.0
    duration_s: float = 20.0
    _before: ReferenceSample = field(init=False, repr=False, compare=False)
    _after: ReferenceSample = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        start = _position_vector(self.start_m, "start_m")
        target = _position_vector(self.target_m, "target_m")
        if not (math.isfinite(self.t_step_s) and math.isfinite(self.duration_s)):
            raise ReferenceError("t_step_s and duration_s must be finite")
        for name, p in (("_before", start), ("_after", target)):
            h = hover(self.plant, tuple(p))
            h.x0.setflags(write=False)
            h.u0.setflags(write=False)
            object.__setattr__(self, name, ReferenceSample(h.x0, h.u0))

    @property
    def initial_state(self) -> np.ndarray:
        """Hover at the start point (where the step test begins)."""
        return self._before.x_d.copy()

    def sample(self, t_s: float) -> ReferenceSample:
        return self._after if t_s >= self.t_step_s else self._before


def smoothstep(order: int = SMOOTHNESS_ORDER) -> Polynomial:
    """Polynomial s(tau) on [0, 1] from 0 to 1 with derivatives 1..order zero at both ends.

    s(tau) = tau^(n+1) sum_k C(n+k, k) (1-tau)^k, degree 2n+1 (n = ``order``).
    """
    tau = Polynomial([0.0, 1.0])
    one_minus = Polynomial([1.0, -1.0])
    s = Polynomial([0.0])
    for k in range(order + 1):
        s = s + math.comb(order + k, k) * one_minus**k
    return s * tau ** (order + 1)


def pentagram_vertices(
    center_m: np.ndarray, radius_m: float, phase_rad: float = math.pi / 2
) -> np.ndarray:
    """The six points (5 edges, closed) of a pentagram drawn with one stroke, m.

    Vertices lie on a horizontal circle of ``radius_m`` about ``center_m``; consecutive points
    are two vertices apart (144 degrees), the first one at azimuth ``phase_rad`` (paper frame).
    """
    k = np.arange(6)
    az = phase_rad + k * (4.0 * math.pi / 5.0)
    pts = np.empty((6, 3))
    pts[:, 0] = center_m[0] + radius_m * np.cos(az)
    pts[:, 1] = center_m[1] + radius_m * np.sin(az)
    pts[:, 2] = center_m[2]
    pts[-1] = pts[0]
    return pts


def _unit_and_derivs(
    v: np.ndarray, v1: np.ndarray, v2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r = v/|v| and its first two time derivatives from v, v', v'' (rows: samples)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    r = v / n
    n1 = np.sum(r * v1, axis=-1, keepdims=True)
    n2 = (
        np.sum(v1 * v1, axis=-1, keepdims=True) + np.sum(v * v2, axis=-1, keepdims=True) - n1**2
    ) / n
    r1 = v1 / n - v * n1 / n**2
    r2 = v2 / n - 2.0 * v1 * n1 / n**2 - v * n2 / n**2 + 2.0 * v * n1**2 / n**3
    return r, r1, r2


@dataclass(frozen=True)
class StarReference:
    """A pentagram flown rest-to-rest in a horizontal plane, with flat-output feed-forward.

    The payload position is the flat output: on edge i it is
    ``p_i + (p_{i+1} - p_i) s((t - t_i) / segment_s)`` with :func:`smoothstep` s, after
    ``hold_s`` of hover at the first vertex and followed by hover at the last one.
    The cable direction is along the payload's required force, ``a_P + g E3``; the quad sits
    ``L`` above the payload on the cable; the thrust is along the net force on the quad,
    ``mQ (a_Q + g E3) + mP (a_P + g E3)``, which with the yaw gives roll and pitch
    (Z-Y-X Euler). Cable and Euler rates and accelerations come from 5-point central
    differences of that exact map; u_d solves the model's M(q) q'' = f(q, q', u) for the
    squared rotor speeds in the least-squares sense (the residual is what the paper's
    arm-tip horizontal forces add, see :attr:`max_residual_m_s2`).

    Parameters
    ----------
    plant
        The plant.
    center_m
        Centre of the star, m (paper frame, z up).
    radius_m
        Radius of the star's circumscribed circle, m.
    segment_s
        Time per edge, s. Edge length is ``2 radius sin(72 deg)``; peak speed on an edge is
        about 2.93 edge / segment_s.
    hold_s
        Hover before the first and after the last edge, s.
    yaw_rad
        Constant yaw, rad.
    """

    plant: Plant
    center_m: tuple[float, float, float] = (0.0, 0.0, 1.0)
    radius_m: float = 1.0
    segment_s: float = 4.0
    hold_s: float = 1.0
    yaw_rad: float = 0.0
    _points: np.ndarray = field(init=False, repr=False, compare=False)
    _s: tuple[Polynomial, ...] = field(init=False, repr=False, compare=False)
    _coef: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        center = _position_vector(self.center_m, "center_m")
        for name in ("radius_m", "segment_s"):
            check_positive(name, getattr(self, name), ReferenceError)
        check_positive("hold_s", self.hold_s, ReferenceError, allow_zero=True)
        if not math.isfinite(self.yaw_rad):
            raise ReferenceError("yaw_rad must be finite")
        pts = pentagram_vertices(center, self.radius_m)
        pts.setflags(write=False)
        s = smoothstep()
        derivs = [s]
        for _ in range(4):
            derivs.append(derivs[-1].deriv())
        object.__setattr__(self, "_points", pts)
        object.__setattr__(self, "_s", tuple(derivs))
        # Coefficients of s and its first four derivatives as columns (increasing powers):
        # all five values are one product with the powers of tau (cheaper than five calls).
        coef = np.zeros((len(derivs[0].coef), len(derivs)))
        for k, d in enumerate(derivs):
            coef[: len(d.coef), k] = d.coef
        coef.setflags(write=False)
        object.__setattr__(self, "_coef", coef)
        peak_acc = self.peak_acceleration_m_s2
        if peak_acc > 0.5 * self.plant.airframe.gravity_m_s2:
            raise ReferenceError(
                f"the star needs {peak_acc:.2f} m/s^2 of payload acceleration; increase "
                "segment_s or reduce radius_m (at most g/2 is allowed)"
            )

    # -- geometry and timing -------------------------------------------------------------
    @property
    def vertices_m(self) -> np.ndarray:
        """The six path points (first == last), m."""
        return self._points

    @property
    def edge_length_m(self) -> float:
        return float(np.linalg.norm(self._points[1] - self._points[0]))

    @property
    def path_length_m(self) -> float:
        return 5.0 * self.edge_length_m

    @property
    def duration_s(self) -> float:
        return 2.0 * self.hold_s + 5.0 * self.segment_s

    @property
    def mean_speed_m_s(self) -> float:
        """Path length over the time spent on the edges, m/s."""
        return self.path_length_m / (5.0 * self.segment_s)

    @property
    def peak_speed_m_s(self) -> float:
        return self.edge_length_m / self.segment_s * float(self._s[1](0.5))

    @property
    def peak_acceleration_m_s2(self) -> float:
        tau = np.linspace(0.0, 1.0, 2001)
        return self.edge_length_m / self.segment_s**2 * float(np.max(np.abs(self._s[2](tau))))

    @property
    def initial_state(self) -> np.ndarray:
        """Hover at the first vertex."""
        return self.sample(0.0).x_d.copy()

    # -- flat map ------------------------------------------------------------------------
    def payload_derivatives(self, t_s: np.ndarray) -> np.ndarray:
        """Payload position and its first four time derivatives, shape (5, n, 3)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        u = (t - self.hold_s) / self.segment_s
        seg = np.clip(np.floor(u).astype(int), 0, 4)
        tau = np.clip(u - seg, 0.0, 1.0)
        before = u < 0.0
        after = u >= 5.0
        tau = np.where(before, 0.0, np.where(after, 1.0, tau))
        seg = np.where(after, 4, seg)
        p0 = self._points[seg]
        d = self._points[seg + 1] - p0
        out = np.zeros((5, t.size, 3))
        s_k = np.vander(tau, self._coef.shape[0], increasing=True) @ self._coef  # (n, 5)
        out[0] = p0 + d * s_k[:, 0:1]
        moving = ~(before | after)
        for k in range(1, 5):
            scale = np.where(moving, s_k[:, k] / self.segment_s**k, 0.0)
            out[k] = d * scale[:, None]
        return out

    def _angles(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(payload pos/vel/acc (3, n, 3), [alpha, beta, phi, theta] (n, 4)) at t_s."""
        af = self.plant.airframe
        g = af.gravity_m_s2
        e3 = np.array([0.0, 0.0, 1.0])
        p = self.payload_derivatives(t_s)
        v = p[2] + g * e3
        rho, _, rho2 = _unit_and_derivs(v, p[3], p[4])
        beta = np.arcsin(np.clip(-rho[:, 0], -1.0, 1.0))
        alpha = np.arctan2(rho[:, 2], -rho[:, 1])
        acc_q = p[2] + af.cable_length_m * rho2
        force = af.quad_mass_kg * (acc_q + g * e3) + af.payload_mass_kg * v
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        # b3 in the yaw-aligned frame: [sin th cos ph, -sin ph, cos th cos ph]
        fx = c * force[:, 0] + s * force[:, 1]
        fy = -s * force[:, 0] + c * force[:, 1]
        b3 = np.stack([fx, fy, force[:, 2]], axis=-1)
        b3 /= np.linalg.norm(b3, axis=-1, keepdims=True)
        phi = np.arcsin(np.clip(-b3[:, 1], -1.0, 1.0))
        theta = np.arctan2(b3[:, 0], b3[:, 2])
        return p[:3], np.stack([alpha, beta, phi, theta], axis=-1)

    def states(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired states (n, 16) and generalized accelerations q'' (n, 8) at times t_s."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        h = _FD_STEP_S
        n = t.size
        # One evaluation of the flat map on all five stencil points (cheaper per call).
        p_all, ang_all = self._angles(np.concatenate([t + k * h for k in (0, -2, -1, 1, 2)]))
        p = p_all[:, :n]
        ang, am2, am1, ap1, ap2 = (ang_all[i * n : (i + 1) * n] for i in range(5))
        d1 = (am2 - 8.0 * am1 + 8.0 * ap1 - ap2) / (12.0 * h)
        d2 = (-am2 + 16.0 * am1 - 30.0 * ang + 16.0 * ap1 - ap2) / (12.0 * h**2)
        x = np.zeros((t.size, N_STATES))
        x[:, PAYLOAD_POSITION] = p[0]
        x[:, PAYLOAD_VELOCITY] = p[1]
        x[:, _SWING_TILT] = ang
        x[:, _SWING_TILT_RATES] = d1
        x[:, PSI] = self.yaw_rad
        qdd = np.zeros((t.size, N_COORDINATES))
        qdd[:, Q_PAYLOAD_POSITION] = p[2]
        qdd[:, _Q_SWING_TILT] = d2
        return x, qdd

    def sample(self, t_s: float) -> ReferenceSample:
        x, u = self.sample_many(np.array([t_s]))
        return ReferenceSample(x[0], u[0])

    def sample_many(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorized :meth:`sample`: x_d (n, 16) and u_d (n, 4) at times t_s."""
        x, qdd = self.states(t_s)
        u, _ = inverse_dynamics(self.plant, x, qdd)
        return x, u

    def max_residual_m_s2(self, n_samples: int = 1001) -> float:
        """Largest inverse-dynamics residual |q''_model(u_d) - q''_d| over the run (SI)."""
        x, qdd = self.states(np.linspace(0.0, self.duration_s, n_samples))
        return float(np.max(inverse_dynamics(self.plant, x, qdd)[1]))


@dataclass(frozen=True)
class TabulatedReference:
    """Any reference sampled once on a uniform grid and interpolated linearly after.

    For real-time use (the bridge's control loop): :meth:`sample` costs a few microseconds
    whatever the reference, at an interpolation error of about dt^2/8 times the second
    derivative (1e-7 of it at 1 kHz). Before the grid the first sample holds, after it the
    last.

    Parameters
    ----------
    t_s
        Grid times, s (uniform, increasing).
    x_d, u_d
        Samples (n, 16) and (n, 4).
    start_state
        State to start a simulation from (default: the first sample).
    """

    t_s: np.ndarray
    x_d: np.ndarray
    u_d: np.ndarray
    start_state: np.ndarray | None = None

    @classmethod
    def of(cls, reference: Reference, rate_hz: float = 1000.0) -> TabulatedReference:
        """Tabulate ``reference`` at ``rate_hz`` over ``[0, reference.duration_s]``."""
        check_positive("rate_hz", rate_hz, ReferenceError)
        n = int(math.ceil(reference.duration_s * rate_hz)) + 1
        t = np.arange(n) / rate_hz
        x, u = tabulate(reference, t)
        for a in (t, x, u):
            a.setflags(write=False)
        start = getattr(reference, "initial_state", None)
        return cls(t, x, u, None if start is None else np.array(start))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def initial_state(self) -> np.ndarray:
        return np.array(self.x_d[0] if self.start_state is None else self.start_state)

    def sample(self, t_s: float) -> ReferenceSample:
        t = self.t_s
        if t_s <= t[0]:
            return ReferenceSample(self.x_d[0].copy(), self.u_d[0].copy())
        if t_s >= t[-1]:
            return ReferenceSample(self.x_d[-1].copy(), self.u_d[-1].copy())
        dt = t[1] - t[0]
        i = min(int((t_s - t[0]) / dt), len(t) - 2)
        w = (t_s - t[i]) / dt
        return ReferenceSample(
            (1.0 - w) * self.x_d[i] + w * self.x_d[i + 1],
            (1.0 - w) * self.u_d[i] + w * self.u_d[i + 1],
        )


def tabulate(reference: Reference, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x_d (n, 16) and u_d (n, 4) of any reference at times t_s (vectorized if it can be)."""
    t = np.asarray(t_s, dtype=float)
    many = getattr(reference, "sample_many", None)
    if many is not None:
        return many(t)
    samples = [reference.sample(float(tk)) for tk in t]
    return np.array([s.x_d for s in samples]), np.array([s.u_d for s in samples])


def _affine_maps(xs: np.ndarray, mixer: np.ndarray, params: np.ndarray, cols: np.ndarray) -> bool:
    """cols[i, :, 0] = q''(x_i, omega^2 = 0); cols[i, :, 1 + j] = q''(x_i, omega^2 = e_j)."""
    ext = np.zeros(3)
    out = np.empty(8)
    M11 = np.empty((5, 5))
    M22 = np.empty((3, 3))
    wrenches = [np.zeros(6)] + [np.ascontiguousarray(mixer[:, j]) for j in range(mixer.shape[1])]
    accelerations = kernels.accelerations
    for i in range(xs.shape[0]):
        xi = xs[i]
        for j, wrench in enumerate(wrenches):
            if accelerations(xi, wrench, ext, params, out, M11, M22) != kernels.OK:
                return False
            cols[i, :, j] = out
    return True


def inverse_dynamics(plant: Plant, x: np.ndarray, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotor speeds (rad/s) whose accelerations at states x best match q'' (least squares).

    q'' is affine in the squared rotor speeds (the wrench is linear in omega^2 and enters
    M(q) q'' = f linearly), so five evaluations of the model per state give the map exactly.

    Parameters
    ----------
    plant
        The plant.
    x
        States, (n, 16) or (16,).
    qdd
        Wanted generalized accelerations, (n, 8) or (8,), SI units.

    Returns
    -------
    omega, residual
        Rotor speeds ((n, 4) or (4,), model order) and the norm of the remaining
        acceleration mismatch per state (SI units).

    Raises
    ------
    ReferenceError
        If a state is singular for the model or needs rotor speeds outside [0, omega_max].
    """
    xs = np.atleast_2d(np.asarray(x, dtype=float))
    qs = np.atleast_2d(np.asarray(qdd, dtype=float))
    cols = np.empty((len(xs), 8, N_INPUTS + 1))
    if not _affine_maps(np.ascontiguousarray(xs), plant.mixer, plant.params, cols):
        raise ReferenceError("the reference passes through a singular configuration")
    a0 = cols[:, :, 0]
    J = cols[:, :, 1:] - a0[:, :, None]
    b = qs - a0
    Jt = np.swapaxes(J, 1, 2)
    w2 = np.linalg.solve(Jt @ J, (Jt @ b[:, :, None]))[:, :, 0]
    residual = np.linalg.norm((J @ w2[:, :, None])[:, :, 0] - b, axis=1)
    if np.any(w2 < 0) or np.any(w2 > plant.omega_max_rad_s**2):
        raise ReferenceError(
            "the reference needs rotor speeds outside [0, QP_OMEGA_MAX]; fly it slower"
        )
    omega = np.sqrt(w2)
    if np.ndim(x) == 1:
        return omega[0], residual[:1]
    return omega, residual
