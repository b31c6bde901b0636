"""A reference prefilter: set-point jumps become feasible, overshoot-free moves.

The paper's step is a set-point jump: at once the whole step is payload position error
while the integrals of that error (the integrator channels of ebar) start at zero, so the
integrators wind up during the move and the payload overshoots by 40-50 %. A user moving a
payload wants the move without the overshoot. The prefilter leaves the law and its gain as
they are and changes only what they are asked to follow:

- a **jump** of the reference (a change of the payload position that the reference's own
  velocity does not explain) is taken out as an offset ``d = x_f - x_d`` (16 states) that
  then decays along a *reference model*, the hover linearization driven by a gentle LQR
  gain: ``d' = (A - B K_r) d``, with the feed-forward ``u_f = u_d - K_r d``. The filtered
  reference (x_f, u_f) is thereby a trajectory of the linearized plant: the law, following
  it, sees almost no error during the move, so its integrators do not wind up, and the
  move has the reference model's shape (no overshoot with the default weights: 0.6 % on
  the linear model, 5 % settling 3.7 s for the paper's step, peak feed-forward change
  60 rad/s);
- a **smooth** reference (the star, a mission's polynomial legs) passes unchanged, as
  nothing of it is a jump;
- on the first sample (or :meth:`Prefilter.engage`) the offset starts at the measured state
  minus the reference, so a set-point given away from the payload is a move too.

Off for ``quadpayload paper`` (the paper's step, as printed); on by default for flights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from quadpayload.bridge.control.reference import ReferenceSample
from quadpayload.firmware_params import QuadPayloadError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant.state import ANGLES, N_STATES, PAYLOAD_POSITION, PAYLOAD_VELOCITY, RATES

_POS = np.array(PAYLOAD_POSITION)
_VEL = np.array(PAYLOAD_VELOCITY)


class PrefilterError(QuadPayloadError, ValueError):
    """A prefilter setting is out of range."""


@dataclass(frozen=True)
class PrefilterConfig:
    """Weights of the reference model's LQR gain (each 1 / acceptable error, SI units).

    Attributes
    ----------
    position, velocity, angle, rate
        State weights: payload position (1/m), velocities (s/m), angles (1/rad: swing,
        tilt, yaw), angular rates (s/rad).
    input
        Rotor-speed weight, per rad/s: larger is a gentler, slower move.
    jump_threshold_m
        A change of the payload set-point that its velocity does not explain by more than
        this (m, any axis) is a jump.
    """

    position: float = 1.0
    velocity: float = 0.8
    angle: float = 1.0
    rate: float = 1.0
    input: float = 0.02
    jump_threshold_m: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "angle", "rate", "input", "jump_threshold_m"):
            check_positive(f"prefilter {name}", getattr(self, name), PrefilterError)

    def state_weights(self) -> np.ndarray:
        w = np.empty(N_STATES)
        w[list(PAYLOAD_POSITION)] = self.position
        w[list(PAYLOAD_VELOCITY)] = self.velocity
        w[list(ANGLES)] = self.angle
        w[[i for i in RATES if i not in PAYLOAD_VELOCITY]] = self.rate
        return w


def reference_gain(A: np.ndarray, B: np.ndarray, config: PrefilterConfig) -> np.ndarray:
    """LQR gain K_r (4 x 16) of the reference model ``d' = (A - B K_r) d``.

    Raises
    ------
    PrefilterError
        If the Riccati equation has no stabilizing solution.
    """
    Q = np.diag(config.state_weights() ** 2)
    R = config.input**2 * np.eye(B.shape[1])
    try:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise PrefilterError(f"no reference model for these weights: {exc}") from None
    return np.linalg.solve(R, B.T @ P)


#: Resolution of a varying step's transition, s (:meth:`Prefilter._transition`).
TRANSITION_TICK_S = 1e-4
#: Powers exp(Acl 2^k h) kept: steps up to 2^14 h = 1.6 s are composed; longer ones exact.
TRANSITION_DOUBLINGS = 14
#: Distinct steps whose transition is computed exactly and kept.
TRANSITION_EXACT_KEPT = 4


class Prefilter:
    """The set-point prefilter of one airframe.

    Parameters
    ----------
    A, B
        Hover linearization (16 x 16, 16 x 4; :func:`sim.model.linearize`).
    config
        Weights of the reference model.
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, config: PrefilterConfig | None = None) -> None:
        self.config = config or PrefilterConfig()
        self.A = np.asarray(A, dtype=float)
        self.B = np.asarray(B, dtype=float)
        self.K = reference_gain(self.A, self.B, self.config)
        self._Acl = self.A - self.B @ self.K
        self._phis: dict[float, np.ndarray] = {}
        # exp(Acl 2^k h), k = 0 .. TRANSITION_DOUBLINGS - 1, made here (off the control clock)
        self._doublings = [scipy.linalg.expm(self._Acl * TRANSITION_TICK_S)]
        for _ in range(TRANSITION_DOUBLINGS - 1):
            self._doublings.append(self._doublings[-1] @ self._doublings[-1])
        self.reset()

    @classmethod
    def for_airframe(cls, airframe, config: PrefilterConfig | None = None) -> Prefilter:
        from quadpayload.sim.plant.model import Plant, linearize

        lin = linearize(Plant.from_airframe(airframe))
        return cls(lin.A, lin.B, config)

    def reset(self) -> None:
        self._d = np.zeros(N_STATES)
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    @property
    def offset(self) -> np.ndarray:
        """Filtered minus raw reference state (16)."""
        return self._d.copy()

    def engage(self, t_s: float, x: np.ndarray, ref: ReferenceSample) -> None:
        """Start the filtered reference at the measured state x (16)."""
        x_d = np.asarray(ref.x_d, dtype=float)
        d = np.asarray(x, dtype=float) - x_d
        idx = list(ANGLES)
        d[idx] = np.remainder(d[idx] + math.pi, 2.0 * math.pi) - math.pi
        self._d = d
        self._last = (
            float(t_s),
            x_d[list(PAYLOAD_POSITION)].copy(),
            x_d[list(PAYLOAD_VELOCITY)].copy(),
        )

    def _transition(self, dt: float) -> np.ndarray:
        """exp(Acl dt): exact (and kept) for the first few distinct steps, which is every step
        of a fixed-rate loop; a loop whose steps vary (times from a wall clock) gets it as a
        product of kept powers exp(Acl 2^k h) (h = ``TRANSITION_TICK_S``) and a series for the
        remainder: a few matrix products per call instead of a matrix exponential, whose LAPACK
        calls cost milliseconds on a loaded machine (threaded OpenBLAS on a 16 x 16)."""
        # keyed to the nanosecond: t_s - t_last of a fixed-rate loop differs in the last bits
        key = round(dt, 9)
        phi = self._phis.get(key)
        if phi is not None:
            return phi
        n = int(dt // TRANSITION_TICK_S)
        if len(self._phis) < TRANSITION_EXACT_KEPT or n >= 1 << TRANSITION_DOUBLINGS:
            phi = scipy.linalg.expm(self._Acl * key)
            if len(self._phis) < TRANSITION_EXACT_KEPT:
                self._phis[key] = phi
            return phi
        # The remainder r < h by its Taylor series to third order (|Acl r| < 0.01 here).
        ar = self._Acl * (dt - n * TRANSITION_TICK_S)
        ar2 = ar @ ar
        phi = np.eye(len(ar)) + ar + ar2 / 2.0 + ar2 @ ar / 6.0
        for k in range(n.bit_length()):
            if n >> k & 1:
                phi = self._doublings[k] @ phi
        return phi

    def __call__(self, t_s: float, x: np.ndarray, ref: ReferenceSample) -> ReferenceSample:
        """The filtered reference sample at t_s (x: the measured state, used on the first
        call only)."""
        x_d = np.asarray(ref.x_d, dtype=float)
        u_d = np.asarray(ref.u_d, dtype=float)
        t_s = float(t_s)
        if (x_d.shape != (N_STATES,) or u_d.shape != (self.B.shape[1],)
                or not math.isfinite(x_d.sum() + u_d.sum() + t_s)):  # fmt: skip
            raise PrefilterError("reference sample malformed or not finite; nothing filtered")
        if self._last is None:
            if not np.all(np.isfinite(np.asarray(x, dtype=float))):
                raise PrefilterError("state not finite; the prefilter cannot start from it")
            self.engage(t_s, x, ref)
        t_last, p_last, v_last = self._last
        p = x_d[_POS]
        v = x_d[_VEL]
        dt = t_s - t_last if t_s > t_last else 0.0
        if dt > 0 and self._d.any():  # a zero offset stays zero: skip the product
            self._d = self._transition(dt) @ self._d
        jump = p - (p_last + 0.5 * (v + v_last) * dt)
        if np.abs(jump).max() > self.config.jump_threshold_m:
            self._d[_POS] -= jump
        self._last = (t_s, p, v)
        if not self._d.any():
            return ReferenceSample(x_d, u_d)
        return ReferenceSample(x_d + self._d, u_d - self.K @ self._d)


class PrefilteredLaw:
    """A law whose reference goes through a :class:`Prefilter` first (same interface)."""

    def __init__(self, law, prefilter: Prefilter) -> None:
        self.law = law
        self.prefilter = prefilter

    def __getattr__(self, name: str):
        return getattr(self.law, name)

    @property
    def config(self):
        """The wrapped law's configuration (settable: a live airframe change sets it)."""
        return self.law.config

    @config.setter
    def config(self, value) -> None:
        self.law.config = value

    def reset(self) -> None:
        self.law.reset()
        self.prefilter.reset()

    def engage(self, t_s, x, ref, omega_now_rad_s) -> None:
        """Start the filtered reference at ``x`` and take over without a jump.

        The law's error is then zero, so what its integrators take on is the trim alone
        (``omega_now - u_d``); the filtered feed-forward's correction (``u_d - u_f = K_r d``:
        the reference model's input that brings the state back, gone as its offset decays)
        goes to the law's decaying offset instead. In the integrators it would stay for their
        own, much slower time: a 5 mrad pitch at engagement then drifts the payload 9 cm.
        """
        self.prefilter.engage(t_s, x, ref)
        filtered = self.prefilter(t_s, x, ref)
        transient = np.asarray(ref.u_d, dtype=float) - filtered.u_d
        self.law.engage(t_s, x, filtered, omega_now_rad_s, transient)

    def update(self, t_s, x, ref):
        return self.law.update(t_s, x, self.prefilter(t_s, x, ref))
