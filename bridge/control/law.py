"""The paper's tracking law u = u_d + K ebar (eq. 14) with saturation, anti-windup and
bumpless transfer.

``ebar = [x_d - x (16, paper order); integral of (x_dP - x_P) dt (3)]`` and the closed loop of
the linearization is ``ebar' = (Abar - [B; 0] K) ebar`` (PAPER_NOTES.md, signs). The law holds
no simulator and no clock: the caller passes the time with every update, so the same object
runs in the in-process simulator (:mod:`quadpayload.bridge.analysis.closed_loop`) and in the bridge
process.

Anti-windup is conditional integration: an integration step is dropped when a rotor command
is saturated and the step would push that rotor further into its limit. Bumpless transfer
(on :meth:`TrackingLaw.engage` and :meth:`TrackingLaw.set_gains`) picks the integral state
that best reproduces the rotor speeds in use and carries the rest (e.g. a yaw difference the
integrators cannot express) as an offset that decays with ``bumpless_tau_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant.state import (
    ANGLES,
    N_INPUTS,
    N_INTEGRALS,
    N_STATES,
    N_TRACKING,
    PAYLOAD_POSITION,
)

# Angle errors (ANGLES: alpha, beta, phi, theta, psi) are wrapped to (-pi, pi], so a yaw of
# +179 deg against a desired -179 deg is an error of 2 deg, not 358.


class LawError(QuadPayloadError, ValueError):
    """The law refused an input (bad gain, non-finite state or reference, time going back)."""


@dataclass(frozen=True)
class LawConfig:
    """Limits and tuning of the law.

    Attributes
    ----------
    omega_max_rad_s
        Upper rotor speed limit, rad/s (``QP_OMEGA_MAX``).
    omega_min_rad_s
        Lower rotor speed limit, rad/s (0: rotors do not reverse).
    bumpless_tau_s
        Time constant with which the bumpless-transfer offset decays, s.
    max_dt_s
        Longest gap between updates that is integrated, s; a longer gap (a stall) integrates
        only this much, so one late update cannot wind the integrators up.
    """

    omega_max_rad_s: float
    omega_min_rad_s: float = 0.0
    bumpless_tau_s: float = 0.5
    max_dt_s: float = 0.1

    def __post_init__(self) -> None:
        check_positive("omega_max_rad_s", self.omega_max_rad_s, LawError)
        if not (0.0 <= self.omega_min_rad_s < self.omega_max_rad_s):
            raise LawError("omega_min_rad_s must lie in [0, omega_max_rad_s)")
        check_positive("bumpless_tau_s", self.bumpless_tau_s, LawError)
        check_positive("max_dt_s", self.max_dt_s, LawError)


def check_gain(K: np.ndarray) -> np.ndarray:
    """K as a read-only (4, 19) float array; raises :class:`LawError` if it is not one."""
    K = np.array(K, dtype=float)
    if K.shape != (N_INPUTS, N_TRACKING):
        raise LawError(f"the gain K must be 4 x 19 (rad/s per unit of ebar), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise LawError("the gain K contains NaN or inf; re-run the synthesis")
    K.setflags(write=False)
    return K


def state_error(x_d: np.ndarray, x: np.ndarray) -> np.ndarray:
    """e = x_d - x (16) with angle errors wrapped to (-pi, pi]."""
    e = np.asarray(x_d, dtype=float) - np.asarray(x, dtype=float)
    e[ANGLES] = -np.remainder(-e[ANGLES] + math.pi, 2.0 * math.pi) + math.pi
    return e


_OK, _NONFINITE = 0, 1
#: :func:`law_step`'s status for a computed command (anything else: a non-finite input).
LAW_OK = _OK


@numba.njit(cache=True, nogil=True)
def law_step(K, x, x_d, u_d, offset, integral, dt, lo, hi, ebar, du, u):
    """One update of u = u_d + K ebar + offset with conditional integration (in place): the
    compiled kernel of :meth:`TrackingLaw.update`, public for compiled loops that run the law
    without its object (:mod:`quadpayload.bridge.analysis.closed_loop_kernel`).

    Writes ebar (19), du = K ebar (4) and the unsaturated command u (4); updates the integral
    (3) unless the step would wind a saturated rotor further. Returns (status, integrated).
    """
    for i in range(N_STATES):
        if not (math.isfinite(x[i]) and math.isfinite(x_d[i])):
            return _NONFINITE, False
    for i in range(N_INPUTS):
        if not math.isfinite(u_d[i]):
            return _NONFINITE, False
    for i in range(N_STATES):
        ebar[i] = x_d[i] - x[i]
    for i in ANGLES:  # wrap to (-pi, pi]
        ebar[i] = -((-ebar[i] + math.pi) % (2.0 * math.pi)) + math.pi
    for j in range(N_INTEGRALS):
        ebar[N_STATES + j] = integral[j]
    e_pos = np.empty(N_INTEGRALS)
    for j in range(N_INTEGRALS):
        e_pos[j] = ebar[PAYLOAD_POSITION[j]]
    base = np.empty(N_INPUTS)
    push = np.empty(N_INPUTS)
    winding = False
    for r in range(N_INPUTS):
        acc = u_d[r] + offset[r]
        for c in range(N_TRACKING):
            acc += K[r, c] * ebar[c]
        p = 0.0
        for j in range(N_INTEGRALS):
            p += K[r, N_STATES + j] * dt * e_pos[j]
        base[r] = acc
        push[r] = p
        cand = acc + p
        if (cand > hi and p > 0.0) or (cand < lo and p < 0.0):
            winding = True
    integrate = not winding
    for r in range(N_INPUTS):
        u[r] = base[r] + (push[r] if integrate else 0.0)
    if integrate:
        for j in range(N_INTEGRALS):
            integral[j] += dt * e_pos[j]
            ebar[N_STATES + j] = integral[j]
    for r in range(N_INPUTS):
        u[r] -= offset[r]
        du[r] = u[r] - u_d[r]
        u[r] += offset[r]
    return _OK, integrate


def _checked(v: np.ndarray, n: int, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape != (n,):
        raise LawError(f"{what} must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise LawError(f"{what} contains NaN or inf; refusing to compute a command")
    return v


def _shaped(v: np.ndarray, n: int, what: str) -> np.ndarray:
    """v as a contiguous float array of shape (n,); finiteness is checked by the kernel."""
    v = np.ascontiguousarray(v, dtype=float)
    if v.shape != (n,):
        raise LawError(f"{what} must have shape ({n},), got {v.shape}")
    return v


class TrackingLaw:
    """u = u_d + K ebar with rotor saturation, conditional-integration anti-windup and
    bumpless engagement / gain swaps.

    Parameters
    ----------
    K
        Gain (4, 19): rad/s per unit of ebar, model rotor order.
    config
        Limits and tuning.

    Notes
    -----
    Call :meth:`engage` when taking over from another controller (or a hover), then
    :meth:`update` once per control period with the current time, state and reference
    sample. An :meth:`update` on a law that was not engaged engages it with a zero integral
    state and no offset (the textbook start of a step response).
    """

    def __init__(self, K: np.ndarray, config: LawConfig) -> None:
        self._K = check_gain(K)
        self.config = config
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything: integrators to zero, no offset, not engaged."""
        self._integral = np.zeros(N_INTEGRALS)
        self._offset = np.zeros(N_INPUTS)
        self._offset_t_s = 0.0
        self._t_last: float | None = None
        self._ebar = np.zeros(N_TRACKING)
        self._du = np.zeros(N_INPUTS)
        self._u_unsat = np.zeros(N_INPUTS)
        self._saturated = np.zeros(N_INPUTS, dtype=bool)
        self._integrating = True
        self.engaged = False

    @property
    def K(self) -> np.ndarray:
        """The gain in use (read-only)."""
        return self._K

    @property
    def integral_m_s(self) -> np.ndarray:
        """Integral of the payload position error (x_dP - x_P), m s (copy)."""
        return self._integral.copy()

    @property
    def last_ebar(self) -> np.ndarray:
        """ebar used by the last update (19, copy)."""
        return self._ebar.copy()

    @property
    def last_du(self) -> np.ndarray:
        """K ebar of the last update (4, rad/s, before saturation, without offset)."""
        return self._du.copy()

    @property
    def last_unsaturated_rad_s(self) -> np.ndarray:
        """The last command before saturation (4, rad/s)."""
        return self._u_unsat.copy()

    @property
    def saturated(self) -> np.ndarray:
        """Which rotors the last update clipped (4, bool)."""
        return self._saturated.copy()

    @property
    def integrating(self) -> bool:
        """False when the last update dropped its integration step (anti-windup)."""
        return self._integrating

    def offset_rad_s(self, t_s: float) -> np.ndarray:
        """The decaying bumpless-transfer offset at time t_s (4, rad/s)."""
        age = max(0.0, t_s - self._offset_t_s)
        return self._offset * math.exp(-age / self.config.bumpless_tau_s)

    # -- transfer ------------------------------------------------------------------------
    def _match(self, K: np.ndarray, e: np.ndarray, target_du: np.ndarray) -> tuple:
        """Integral state z and residual r with K [e; z] + r = target_du, |r| least."""
        K_e, K_i = K[:, :N_STATES], K[:, N_STATES:]
        rhs = target_du - K_e @ e
        z, *_ = np.linalg.lstsq(K_i, rhs, rcond=None)
        return z, rhs - K_i @ z

    def engage(
        self,
        t_s: float,
        x: np.ndarray,
        ref: object,
        omega_now_rad_s: np.ndarray,
        transient_rad_s: np.ndarray | None = None,
    ) -> None:
        """Take over without a jump: the first command equals ``omega_now_rad_s``.

        Parameters
        ----------
        t_s
            Current time, s.
        x
            Current state (16, paper order).
        ref
            Reference sample with ``x_d`` (16) and ``u_d`` (4, rad/s).
        omega_now_rad_s
            Rotor speeds being applied now (4, rad/s, model order).
        transient_rad_s
            The part of ``omega_now - u_d`` that passes by itself (4, rad/s; e.g. a
            prefilter's feed-forward correction, which decays with its reference model): it
            goes to the decaying offset, not to the integrators, which would hold it long
            after it is gone. Default none.
        """
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise LawError("time must be finite")
        x = _checked(x, N_STATES, "state x")
        x_d = _checked(ref.x_d, N_STATES, "reference x_d")
        u_d = _checked(ref.u_d, N_INPUTS, "reference u_d")
        omega_now = _checked(omega_now_rad_s, N_INPUTS, "omega_now")
        transient = (
            np.zeros(N_INPUTS)
            if transient_rad_s is None
            else _checked(transient_rad_s, N_INPUTS, "transient")
        )
        e = state_error(x_d, x)
        z, r = self._match(self._K, e, omega_now - u_d - transient)
        self._integral = z
        self._offset = r + transient
        self._offset_t_s = t_s
        self._t_last = t_s
        self.engaged = True

    def set_gains(
        self, K: np.ndarray, t_s: float | None = None, u_d_shift: np.ndarray | None = None
    ) -> None:
        """Swap the gain without a jump in the command.

        The integral state is re-chosen so the new gain reproduces the last command as well
        as it can; what is left becomes a decaying offset. Before any update the gain is
        just replaced.

        Parameters
        ----------
        K
            The new gain (4, 19).
        t_s
            Time of the swap, s (default: the last update's).
        u_d_shift
            How the reference's feed-forward u_d changes with the swap (new minus old, 4,
            rad/s), e.g. new hover speeds for a new payload mass: the matched part absorbs
            it, so the command still does not jump.
        """
        K_new = check_gain(K)
        shift = (
            np.zeros(N_INPUTS) if u_d_shift is None else _checked(u_d_shift, N_INPUTS, "u_d_shift")
        )
        if not self.engaged or self._t_last is None:
            self._K = K_new
            return
        t = self._t_last if t_s is None else float(t_s)
        e = self._ebar[:N_STATES]
        old_du = self._K @ self._ebar + self.offset_rad_s(t) - shift
        z, r = self._match(K_new, e, old_du)
        self._K = K_new
        self._integral = z
        self._offset = r
        self._offset_t_s = t
        self._ebar = np.concatenate([e, z])

    # -- the law -------------------------------------------------------------------------
    def update(self, t_s: float, x: np.ndarray, ref: object) -> np.ndarray:
        """Rotor speed command (4, rad/s, model order) for state x and reference sample ref.

        Raises
        ------
        LawError
            If x or the reference is malformed or non-finite, or time runs backwards; the
            caller keeps its previous safe action (nothing here is half-updated).
        """
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise LawError("time must be finite")
        x = _shaped(x, N_STATES, "state x")
        x_d = _shaped(ref.x_d, N_STATES, "reference x_d")
        u_d = _shaped(ref.u_d, N_INPUTS, "reference u_d")
        starting = not self.engaged
        t_last = t_s if starting else self._t_last
        if t_s < t_last:
            raise LawError(f"time went backwards: {t_s} s after {t_last} s")
        dt = min(t_s - t_last, self.config.max_dt_s)
        if starting:
            offset, integral = np.zeros(N_INPUTS), np.zeros(N_INTEGRALS)
        else:
            offset, integral = self.offset_rad_s(t_s), self._integral.copy()
        lo, hi = self.config.omega_min_rad_s, self.config.omega_max_rad_s
        ebar = np.empty(N_TRACKING)
        du = np.empty(N_INPUTS)
        u = np.empty(N_INPUTS)
        status, integrated = law_step(
            self._K, x, x_d, u_d, offset, integral, dt, lo, hi, ebar, du, u
        )
        if status != _OK:
            raise LawError("state or reference contains NaN or inf; refusing to compute a command")
        if starting:
            self.reset()
            self.engaged = True
            self._offset_t_s = t_s
        self._integral = integral
        self._integrating = bool(integrated)
        self._t_last = t_s
        self._ebar = ebar
        self._du = du
        self._u_unsat = u
        self._saturated = (u > hi) | (u < lo)
        return np.clip(u, lo, hi)
