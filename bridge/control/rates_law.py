"""The tracking law on the rates plant: body-rate setpoints and thrust from u = u_d + K ebar.

The same law as :mod:`bridge.control.law` (eq. 14: ``ebar = [x_d - x; integral of the payload
position error]``, conditional-integration anti-windup, bumpless engagement), with the
rates design's inputs ``v = [p_sp, q_sp, r_sp (FRD, rad/s), T / THRUST_UNIT]``
(:mod:`bridge.control.rate_plant`) and per-input limits: the body rates within the vehicle's
``MC_*RATE_MAX``, the thrust within [0, 1]. The feed-forward ``v_d`` is the reference's body
rates and the collective thrust of its rotor speeds (:func:`rates_feedforward`).
"""

from __future__ import annotations

import math

import numpy as np

from quadpayload.bridge.control.law import LawError, check_gain, state_error
from quadpayload.bridge.control.rate_plant import THRUST_UNIT
from quadpayload.firmware_params import Airframe, RateLoopParams
from quadpayload.sim.plant.state import (
    DPHI,
    DPSI,
    DTHETA,
    N_INTEGRALS,
    N_STATES,
    N_TRACKING,
    PAYLOAD_POSITION,
    PHI,
    THETA,
)

#: Design units per command unit: rates as they are, thrust in THRUST_UNIT.
_UNIT = np.array([1.0, 1.0, 1.0, THRUST_UNIT])


def rates_feedforward(
    x_d: np.ndarray, u_d_rad_s: np.ndarray, airframe: Airframe, rates: RateLoopParams
) -> np.ndarray:
    """Command ``[p, q, r (FRD, rad/s), T]`` that holds the reference: its body rates and the
    collective thrust whose allocation gives its rotor speeds (mean relative thrust through
    PX4's thrust curve ``t = f u^2 + (1 - f) u``)."""
    phi, theta = x_d[PHI], x_d[THETA]
    dphi, dtheta, dpsi = x_d[DPHI], x_d[DTHETA], x_d[DPSI]
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    p = dphi - st * dpsi
    q = cf * dtheta + sf * ct * dpsi
    r = -sf * dtheta + cf * ct * dpsi
    u = np.asarray(u_d_rad_s, dtype=float) / airframe.omega_max_rad_s
    f = rates.thrust_model_factor
    t = f * u**2 + (1.0 - f) * u
    return np.array([p, -q, -r, float(np.mean(t))])


class RatesLaw:
    """v = v_d + K ebar with per-input saturation, anti-windup and bumpless engagement.

    Parameters
    ----------
    K
        Rates design gain (4, 19), design units per unit of ebar.
    rate_max_rad_s
        Body-rate limits per axis (the vehicle's MC_*RATE_MAX), rad/s.
    bumpless_tau_s
        Decay of the engagement offset, s.
    max_dt_s
        Longest gap integrated, s.
    """

    def __init__(
        self,
        K: np.ndarray,
        rate_max_rad_s: tuple[float, float, float],
        bumpless_tau_s: float = 0.5,
        max_dt_s: float = 0.1,
    ) -> None:
        self._K = check_gain(K)
        rmax = np.asarray(rate_max_rad_s, dtype=float)
        if rmax.shape != (3,) or not np.all(np.isfinite(rmax)) or np.any(rmax <= 0):
            raise LawError(f"rate limits must be 3 positive numbers, got {rate_max_rad_s!r}")
        self.lo = np.concatenate([-rmax, [0.0]])
        self.hi = np.concatenate([rmax, [1.0]])
        self.bumpless_tau_s = float(bumpless_tau_s)
        self.max_dt_s = float(max_dt_s)
        self.reset()

    def reset(self) -> None:
        self._integral = np.zeros(N_INTEGRALS)
        self._offset = np.zeros(4)
        self._offset_t_s = 0.0
        self._t_last: float | None = None
        self.last_ebar = np.zeros(N_TRACKING)
        self.last_du = np.zeros(4)
        self.saturated = np.zeros(4, dtype=bool)
        self.engaged = False

    @property
    def K(self) -> np.ndarray:
        return self._K

    def _offset_at(self, t_s: float) -> np.ndarray:
        age = max(0.0, t_s - self._offset_t_s)
        return self._offset * math.exp(-age / self.bumpless_tau_s)

    def engage(self, t_s: float, x: np.ndarray, x_d: np.ndarray, v_d: np.ndarray,
               v_now: np.ndarray) -> None:  # fmt: skip
        """Take over without a jump: the first command equals ``v_now`` ([p, q, r, T])."""
        e = state_error(_finite(x_d, N_STATES, "x_d"), _finite(x, N_STATES, "x"))
        target = (_finite(v_now, 4, "v_now") - _finite(v_d, 4, "v_d")) / _UNIT
        K_e, K_i = self._K[:, :N_STATES], self._K[:, N_STATES:]
        rhs = target - K_e @ e
        z, *_ = np.linalg.lstsq(K_i, rhs, rcond=None)
        self._integral = z
        self._offset = rhs - K_i @ z
        self._offset_t_s = self._t_last = float(t_s)
        self.engaged = True

    def update(self, t_s: float, x: np.ndarray, x_d: np.ndarray, v_d: np.ndarray) -> np.ndarray:
        """Command ``[p, q, r (FRD, rad/s), T]`` within the limits.

        Raises
        ------
        LawError
            For a non-finite state or reference, or time running backwards.
        """
        x = _finite(x, N_STATES, "state x")
        x_d = _finite(x_d, N_STATES, "reference x_d")
        v_d = _finite(v_d, 4, "feed-forward v_d")
        t_s = float(t_s)
        if not self.engaged:
            self.reset()
            self.engaged = True
            self._t_last = self._offset_t_s = t_s
        if t_s < self._t_last:
            raise LawError(f"time went backwards: {t_s} s after {self._t_last} s")
        dt = min(t_s - self._t_last, self.max_dt_s)
        e = state_error(x_d, x)
        e_pos = e[PAYLOAD_POSITION]
        offset = self._offset_at(t_s)
        ebar = np.concatenate([e, self._integral])
        base = v_d + _UNIT * (self._K @ ebar + offset)
        push = _UNIT * (self._K[:, N_STATES:] @ (dt * e_pos))
        cand = base + push
        winding = np.any(((cand > self.hi) & (push > 0)) | ((cand < self.lo) & (push < 0)))
        if not winding:
            self._integral = self._integral + dt * e_pos
            ebar[N_STATES:] = self._integral
            base = cand
        self._t_last = t_s
        self.last_ebar = ebar
        self.last_du = (base - v_d) / _UNIT - offset
        self.saturated = (base > self.hi) | (base < self.lo)
        return np.clip(base, self.lo, self.hi)


def _finite(v: np.ndarray, n: int, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape != (n,):
        raise LawError(f"{what} must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise LawError(f"{what} contains NaN or inf; refusing to compute a command")
    return v
