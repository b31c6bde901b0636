"""Figures of merit of a closed-loop trajectory, as pure functions of arrays.

All take samples at the control instants (``t_s`` increasing) in the paper's state order
and SI units. A quantity that is undefined for the run (e.g. a rise time of a response that
never reaches 90 %) is ``nan``, never a made-up number.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import ALPHA, BETA, DPHI, DTHETA, PAYLOAD_POSITION


class MetricsError(QuadPayloadError, ValueError):
    """The arrays given to a metric do not fit together."""


def _check_series(t_s: np.ndarray, *arrays: np.ndarray) -> np.ndarray:
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
        raise MetricsError("t_s must be a strictly increasing 1-D array of at least 2 samples")
    for a in arrays:
        if len(a) != t.size:
            raise MetricsError(f"a series has {len(a)} samples, t_s has {t.size}")
    return t


def step_progress(position_m: np.ndarray, start_m: np.ndarray, target_m: np.ndarray) -> np.ndarray:
    """Fraction of the step done: projection of p - start on the step direction, / |step|."""
    d = np.asarray(target_m, dtype=float) - np.asarray(start_m, dtype=float)
    dd = float(d @ d)
    if dd == 0:
        raise MetricsError("start and target coincide: a step of zero length has no progress")
    return (np.asarray(position_m, dtype=float) - start_m) @ d / dd


def rise_time(t_s: np.ndarray, progress: np.ndarray, low: float = 0.1, high: float = 0.9) -> float:
    """Time from first reaching ``low`` to first reaching ``high`` of the step, s (nan if not)."""
    t = _check_series(t_s, progress)
    p = np.asarray(progress, dtype=float)
    i_lo = np.flatnonzero(p >= low)
    i_hi = np.flatnonzero(p >= high)
    if i_lo.size == 0 or i_hi.size == 0:
        return math.nan
    return float(t[i_hi[0]] - t[i_lo[0]])


def settling_time(t_s: np.ndarray, error: np.ndarray, band: float) -> float:
    """Time from t_s[0] after which ``error`` stays within ``band``, s.

    nan if the last sample is still outside the band (not settled within the run).
    """
    t = _check_series(t_s, error)
    outside = np.flatnonzero(np.asarray(error, dtype=float) > band)
    if outside.size == 0:
        return 0.0
    if outside[-1] == t.size - 1:
        return math.nan
    return float(t[outside[-1] + 1] - t[0])


def overshoot(progress: np.ndarray) -> float:
    """Largest excursion beyond the target along the step, as a fraction of the step (>= 0)."""
    return max(0.0, float(np.max(progress)) - 1.0)


def rms(t_s: np.ndarray, values: np.ndarray) -> float:
    """Time-weighted RMS (trapezoidal) of a scalar series."""
    t = _check_series(t_s, values)
    v = np.asarray(values, dtype=float)
    return math.sqrt(float(np.trapezoid(v**2, t)) / float(t[-1] - t[0]))


def tilt_rate(x: np.ndarray) -> np.ndarray:
    """|(phi', theta')| of each sample, rad/s."""
    return np.hypot(x[:, DPHI], x[:, DTHETA])


def cable_angle(x: np.ndarray) -> np.ndarray:
    """Angle between the cable and the vertical, rad: arccos(sin alpha cos beta)."""
    return np.arccos(np.clip(np.sin(x[:, ALPHA]) * np.cos(x[:, BETA]), -1.0, 1.0))


@dataclass(frozen=True)
class StepMetrics:
    """Figures of merit of a step response (units in the names; fractions are 0..1)."""

    rise_time_s: float
    settling_time_s: float
    overshoot: float
    peak_tilt_rate_rad_s: float
    rms_tilt_rate_rad_s: float
    max_alpha_swing_rad: float
    max_beta_swing_rad: float
    max_swing_rad: float
    max_rotor_rad_s: float
    min_rotor_rad_s: float
    saturation_time_s: float
    control_effort_rad2_s: float
    final_error_m: float

    def to_dict(self) -> dict[str, float | None]:
        """Plain dict; nan becomes None (JSON null)."""
        return {
            k: (None if isinstance(v, float) and math.isnan(v) else v)
            for k, v in asdict(self).items()
        }


def step_metrics(
    t_s: np.ndarray,
    x: np.ndarray,
    omega_rad_s: np.ndarray,
    saturated: np.ndarray,
    du_rad_s: np.ndarray,
    start_m: np.ndarray,
    target_m: np.ndarray,
    settle_band: float = 0.05,
) -> StepMetrics:
    """All step figures of one run.

    Parameters
    ----------
    t_s
        Sample times, s (n,).
    x
        States (n, 16).
    omega_rad_s
        Rotor speeds applied (n, 4).
    saturated
        Rotors the law clipped at each sample (n, 4) or (n,).
    du_rad_s
        Feedback part of the command, K ebar (n, 4); the control effort is its
        time-integrated squared norm.
    start_m, target_m
        Payload start and target, m.
    settle_band
        Settling band as a fraction of the step length (5 %).
    """
    t = _check_series(t_s, x, omega_rad_s, saturated, du_rad_s)
    start = np.asarray(start_m, dtype=float)
    target = np.asarray(target_m, dtype=float)
    pos = x[:, PAYLOAD_POSITION]
    prog = step_progress(pos, start, target)
    err = np.linalg.norm(pos - target, axis=1)
    step_len = float(np.linalg.norm(target - start))
    w = tilt_rate(x)
    sat_any = np.asarray(saturated, dtype=bool).reshape(t.size, -1).any(axis=1)
    dt = np.diff(t)
    return StepMetrics(
        rise_time_s=rise_time(t, prog),
        settling_time_s=settling_time(t, err, settle_band * step_len),
        overshoot=overshoot(prog),
        peak_tilt_rate_rad_s=float(np.max(w)),
        rms_tilt_rate_rad_s=rms(t, w),
        max_alpha_swing_rad=float(np.max(np.abs(x[:, ALPHA] - math.pi / 2))),
        max_beta_swing_rad=float(np.max(np.abs(x[:, BETA]))),
        max_swing_rad=float(np.max(cable_angle(x))),
        max_rotor_rad_s=float(np.max(omega_rad_s)),
        min_rotor_rad_s=float(np.min(omega_rad_s)),
        saturation_time_s=float(np.sum(dt[sat_any[:-1]])),
        control_effort_rad2_s=float(np.trapezoid(np.sum(np.square(du_rad_s), axis=1), t)),
        final_error_m=float(err[-1]),
    )


@dataclass(frozen=True)
class TrackingMetrics:
    """Tracking of a trajectory: payload position error against the reference."""

    rms_error_m: float
    peak_error_m: float
    final_error_m: float
    max_rotor_rad_s: float
    min_rotor_rad_s: float
    saturation_time_s: float

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def tracking_metrics(
    t_s: np.ndarray,
    position_m: np.ndarray,
    desired_position_m: np.ndarray,
    omega_rad_s: np.ndarray,
    saturated: np.ndarray,
) -> TrackingMetrics:
    """RMS (time-weighted), peak and final payload position error, and rotor figures."""
    t = _check_series(t_s, position_m, desired_position_m, omega_rad_s, saturated)
    err = np.linalg.norm(np.asarray(position_m) - np.asarray(desired_position_m), axis=1)
    sat_any = np.asarray(saturated, dtype=bool).reshape(t.size, -1).any(axis=1)
    return TrackingMetrics(
        rms_error_m=rms(t, err),
        peak_error_m=float(np.max(err)),
        final_error_m=float(err[-1]),
        max_rotor_rad_s=float(np.max(omega_rad_s)),
        min_rotor_rad_s=float(np.min(omega_rad_s)),
        saturation_time_s=float(np.sum(np.diff(t)[sat_any[:-1]])),
    )


def output_norm(ebar: np.ndarray, du_rad_s: np.ndarray, C: np.ndarray, D: np.ndarray) -> np.ndarray:
    """||z(t)|| with z = C ebar + D du at each sample (e.g. the paper's Fig. 6 ||z2||)."""
    z = np.asarray(ebar) @ np.asarray(C).T + np.asarray(du_rad_s) @ np.asarray(D).T
    return np.linalg.norm(z, axis=1)


def singular_values(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    omega_rad_s: np.ndarray,
    D: np.ndarray | None = None,
) -> np.ndarray:
    """Singular values of C (j w I - A)^-1 B + D at each frequency, shape (n_freq, min(p, m)),
    descending."""
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    w = np.asarray(omega_rad_s, dtype=float)
    M = 1j * w[:, None, None] * np.eye(n)[None] - A[None]
    G = np.asarray(C) @ np.linalg.solve(
        M, np.broadcast_to(np.asarray(B, dtype=complex), (w.size, *np.shape(B)))
    )
    if D is not None:
        G = G + np.asarray(D)
    return np.linalg.svd(G, compute_uv=False)
