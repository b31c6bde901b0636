"""The tracking law for gains designed on the rotor-lag / delay-augmented model.

A gain of :mod:`.augment`'s model is ``du = K_e ebar + K_w e_w + K_xi xi``: besides the
paper's ebar it feeds back the rotor-speed errors ``e_w = u_d - omega`` and the delay states
``xi``. The law provides them itself:

- ``xi`` is a filter of its own commands (the Pade delay state, ``xi' = (2/h)(du - xi)``),
  so it is known exactly;
- ``omega`` comes from ESC telemetry when the caller passes it
  (:meth:`AugmentedLaw.set_rotor_speeds`, e.g. from ESC_STATUS), else from a rotor-lag
  observer run on the commands the law sent: ``omega_hat' = (u_d + du_h - omega_hat) / tau``
  with the model's delayed command ``du_h = 2 xi - du`` (``du`` without a delay). With a
  right model the observer error decays with tau, so the closed loop has the design's poles
  plus ``-1 / tau`` (tests/test_augment.py checks this); :mod:`.margins` certifies it for
  the plant's tau varying around the design's.

The ebar part, saturation, anti-windup and bumpless transfer are :class:`.law.TrackingLaw`'s:
the extra terms enter it as an addition to the feed-forward, so its conditional integration
sees the whole command. Both propagate exactly (zero-order hold) between updates.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import scipy.linalg

from quadpayload.bridge.control.augment import Augmentation
from quadpayload.bridge.control.law import LawConfig, LawError, TrackingLaw, _checked
from quadpayload.bridge.control.reference import ReferenceSample

N_IN = 4
N_EBAR = 19


@numba.njit(cache=True, nogil=True)
def observer_step(phi, omega_hat, xi, u_d_last, du_applied):
    """The rotor observer and delay states over one held period (in place): ``phi`` the
    period's ZOH transition (:meth:`AugmentedLaw._phi`), inputs the last u_d and correction."""
    for i in range(N_IN):
        w, x = omega_hat[i], xi[i]
        ud, du = u_d_last[i], du_applied[i]
        omega_hat[i] = phi[0, 0] * w + phi[0, 1] * x + phi[0, 2] * ud + phi[0, 3] * du
        xi[i] = phi[1, 0] * w + phi[1, 1] * x + phi[1, 2] * ud + phi[1, 3] * du


@numba.njit(cache=True, nogil=True)
def extra_feedforward(Kw, Kxi, ew, xi, out):
    """``K_w e_w + K_xi xi`` into ``out`` (4, rad/s): what the augmented terms add to the
    inner law's feed-forward (sums in index order, the same in the compiled campaign loop)."""
    for i in range(N_IN):
        a = 0.0
        for j in range(N_IN):
            a += Kw[i, j] * ew[j]
        b = 0.0
        for j in range(N_IN):
            b += Kxi[i, j] * xi[j]
        out[i] = a + b


class AugmentedLaw:
    """``u = u_d + K [ebar; e_w; xi]`` with a rotor observer (or ESC telemetry).

    Parameters
    ----------
    K
        Gain (4, n) in the state order of ``augmentation.state_names()``.
    augmentation
        The model the gain was designed on (rotor lag tau, model delay h).
    config
        Limits and tuning of the inner :class:`.law.TrackingLaw`.
    telemetry_max_age_s
        ESC readings older than this (at the update's time) are not used; the observer is.
    """

    def __init__(
        self,
        K: np.ndarray,
        augmentation: Augmentation,
        config: LawConfig,
        telemetry_max_age_s: float = 0.1,
    ) -> None:
        self.augmentation = augmentation
        self._config = config
        self.telemetry_max_age_s = float(telemetry_max_age_s)
        self._split(K)
        self._inner = TrackingLaw(self._K[:, :N_EBAR], config)
        self._phi_cache: tuple[float, np.ndarray] | None = None
        self.reset()

    def _split(self, K: np.ndarray) -> None:
        n = len(self.augmentation.state_names())
        K = np.array(K, dtype=float)
        if K.shape != (N_IN, n):
            raise LawError(f"the gain K must be 4 x {n} for this augmented model, got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise LawError("the gain K contains NaN or inf; re-run the synthesis")
        K.setflags(write=False)
        col = N_EBAR
        Kw = np.zeros((N_IN, N_IN))
        Kxi = np.zeros((N_IN, N_IN))
        if self.augmentation.has_rotors:
            Kw, col = K[:, col : col + N_IN], col + N_IN
        if self.augmentation.has_delay:
            Kxi = K[:, col : col + N_IN]
        self._K, self._Kw, self._Kxi = K, Kw, Kxi

    @property
    def config(self) -> LawConfig:
        """Limits and tuning (settable: the inner law follows)."""
        return self._config

    @config.setter
    def config(self, value: LawConfig) -> None:
        self._config = value
        self._inner.config = value

    # -- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything (integrators, observer, delay states, telemetry)."""
        self._inner.reset()
        self._xi = np.zeros(N_IN)
        self._omega_hat: np.ndarray | None = None
        self._du_applied = np.zeros(N_IN)
        self._u_d_last = np.zeros(N_IN)
        self._t_last: float | None = None
        self._measured: tuple[float, np.ndarray] | None = None
        self._du = np.zeros(N_IN)
        self._ew = np.zeros(N_IN)
        self.engaged = False

    @property
    def K(self) -> np.ndarray:
        return self._K

    @property
    def last_ebar(self) -> np.ndarray:
        return self._inner.last_ebar

    @property
    def last_du(self) -> np.ndarray:
        """Whole correction of the last update, u - u_d before saturation (4, rad/s)."""
        return self._du.copy()

    @property
    def last_rotor_error_rad_s(self) -> np.ndarray:
        """e_w = u_d - omega used by the last update (observer or telemetry)."""
        return self._ew.copy()

    @property
    def rotor_estimate_rad_s(self) -> np.ndarray | None:
        """The observer's rotor speeds (4, rad/s), None before the first update."""
        return None if self._omega_hat is None else self._omega_hat.copy()

    @property
    def saturated(self) -> np.ndarray:
        return self._inner.saturated

    @property
    def integrating(self) -> bool:
        return self._inner.integrating

    @property
    def integral_m_s(self) -> np.ndarray:
        return self._inner.integral_m_s

    @property
    def last_unsaturated_rad_s(self) -> np.ndarray:
        return self._inner.last_unsaturated_rad_s

    def offset_rad_s(self, t_s: float) -> np.ndarray:
        return self._inner.offset_rad_s(t_s)

    def set_rotor_speeds(self, omega_rad_s: np.ndarray, t_s: float) -> None:
        """Measured rotor speeds (4, rad/s, model order) at sample time t_s (ESC telemetry).

        Raises
        ------
        LawError
            For a malformed or non-finite reading (nothing is stored).
        """
        omega = _checked(omega_rad_s, N_IN, "rotor speeds")
        if not math.isfinite(float(t_s)):
            raise LawError("rotor speed sample time must be finite")
        self._measured = (float(t_s), omega.copy())

    # -- internals -----------------------------------------------------------------------
    def _phi(self, dt: float) -> np.ndarray:
        """ZOH transition of [omega_hat; xi] with held inputs [u_d; du] (one channel, 4x4)."""
        dt = round(dt, 9)  # a fixed-rate loop's periods differ in the last bits
        if self._phi_cache is not None and self._phi_cache[0] == dt:
            return self._phi_cache[1]
        aug = self.augmentation
        M = np.zeros((4, 4))  # states omega_hat, xi; inputs u_d, du
        if aug.has_delay:
            c = 2.0 / aug.model_delay_s
            M[1, 1], M[1, 3] = -c, c
        if aug.has_rotors:
            it = 1.0 / aug.rotor_lag_s
            M[0, 0], M[0, 2] = -it, it
            if aug.has_delay:
                M[0, 1], M[0, 3] = 2.0 * it, -it
            else:
                M[0, 3] = it
        phi = scipy.linalg.expm(M * dt)
        self._phi_cache = (dt, phi)
        return phi

    def _propagate(self, t_s: float) -> None:
        dt = min(
            max(t_s - (self._t_last if self._t_last is not None else t_s), 0.0),
            self.config.max_dt_s,
        )
        if dt <= 0 or self._omega_hat is None:
            return
        w, xi = self._omega_hat.copy(), self._xi.copy()
        observer_step(self._phi(dt), w, xi, self._u_d_last, self._du_applied)
        self._omega_hat, self._xi = w, xi

    def _rotor_error(self, t_s: float, u_d: np.ndarray) -> np.ndarray:
        if not self.augmentation.has_rotors:
            return np.zeros(N_IN)
        if self._measured is not None and t_s - self._measured[0] <= self.telemetry_max_age_s:
            return u_d - self._measured[1]
        return u_d - self._omega_hat

    def _extra(self, ew: np.ndarray) -> np.ndarray:
        out = np.empty(N_IN)
        extra_feedforward(self._Kw, self._Kxi, np.asarray(ew, dtype=float), self._xi, out)
        return out

    def loop_arrays(self, period_s: float) -> tuple[np.ndarray, ...]:
        """(K of ebar, K_w, K_xi, the transition of one ``period_s``): what a compiled loop
        that runs this law needs (copies, C order)."""
        arrays = (self._K[:, :N_EBAR], self._Kw, self._Kxi, self._phi(period_s))
        return tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)

    # -- transfer ------------------------------------------------------------------------
    def engage(
        self,
        t_s: float,
        x: np.ndarray,
        ref: object,
        omega_now_rad_s: np.ndarray,
        transient_rad_s: np.ndarray | None = None,
    ) -> None:
        """Take over without a jump (see :meth:`.law.TrackingLaw.engage`); the observer
        starts at ``omega_now_rad_s`` and the delay states at the steady state of it.

        ``transient_rad_s`` (the part of ``omega_now - u_d`` that passes by itself) goes to
        the decaying offset with what it makes of the rotor and delay states' terms (both
        are deviations from ``u_d``)."""
        u_d = _checked(ref.u_d, N_IN, "reference u_d")
        omega = _checked(omega_now_rad_s, N_IN, "omega_now")
        self._omega_hat = omega.copy()
        self._xi = omega - u_d
        ew = self._rotor_error(float(t_s), u_d)
        extra = self._extra(ew)
        if transient_rad_s is not None:
            u_steady = u_d + _checked(transient_rad_s, N_IN, "transient")
            ew_steady = self._rotor_error(float(t_s), u_steady)
            steady = np.empty(N_IN)
            extra_feedforward(self._Kw, self._Kxi, ew_steady, omega - u_steady, steady)
            transient_rad_s = transient_rad_s + (steady - extra)
        self._inner.engage(t_s, x, ReferenceSample(ref.x_d, u_d + extra), omega,
                           transient_rad_s)  # fmt: skip
        self._du_applied = omega - u_d
        self._u_d_last = u_d.copy()
        self._t_last = float(t_s)
        self.engaged = True

    def set_gains(
        self, K: np.ndarray, t_s: float | None = None, u_d_shift: np.ndarray | None = None
    ) -> None:
        """Swap the gain without a jump (the change of the extra terms is absorbed too)."""
        old = self._extra(self._ew)
        self._split(K)
        new = self._extra(self._ew)
        shift = np.zeros(N_IN) if u_d_shift is None else np.asarray(u_d_shift, dtype=float)
        self._inner.set_gains(self._K[:, :N_EBAR], t_s, shift + (new - old))

    # -- the law -------------------------------------------------------------------------
    def update(self, t_s: float, x: np.ndarray, ref: object) -> np.ndarray:
        """Rotor speed command (4, rad/s, model order); see :meth:`.law.TrackingLaw.update`."""
        t_s = float(t_s)
        u_d = _checked(ref.u_d, N_IN, "reference u_d")
        if self._t_last is not None and t_s < self._t_last:
            raise LawError(f"time went backwards: {t_s} s after {self._t_last} s")
        state = (self._omega_hat, self._xi)
        if self._omega_hat is None:  # a textbook start: rotors at the feed-forward
            self._omega_hat = u_d.copy()
            self._xi = np.zeros(N_IN)
        else:
            self._propagate(t_s)
        ew = self._rotor_error(t_s, u_d)
        try:
            u = self._inner.update(t_s, x, ReferenceSample(ref.x_d, u_d + self._extra(ew)))
        except LawError:
            self._omega_hat, self._xi = state  # nothing half-updated
            raise
        self._ew = ew
        self._du = self._inner.last_unsaturated_rad_s - u_d
        self._du_applied = u - u_d
        self._u_d_last = u_d.copy()
        self._t_last = t_s
        self.engaged = True
        return u


def make_law(K: np.ndarray, augmentation: Augmentation | None, config: LawConfig):
    """The law for a gain: :class:`.law.TrackingLaw` for the paper's 4 x 19 gains,
    :class:`AugmentedLaw` for gains of an augmented model."""
    if augmentation is None or augmentation.is_nominal:
        return TrackingLaw(K, config)
    return AugmentedLaw(K, augmentation, config)
