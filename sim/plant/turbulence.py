"""Wind: a mean wind plus Dryden turbulence (MIL-F-8785C), and the drag it causes.

Pure math on arrays; :class:`quadpayload.sim.plant.sensing.wind.Wind` composes it, and its
callers (the vehicle, the bridge's closed loop) own when it runs and where the forces go.

Dryden model of MIL-F-8785C (Military Specification, Flying Qualities of Piloted Airplanes,
1980, section 3.7.2), low altitude (h < 1000 ft), with ``h`` and the scale lengths in feet:

- scale lengths ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h) ** 1.2``;
- intensities ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h) ** 0.4``,
  with ``W20`` the wind speed 20 ft above the ground (light turbulence 15 kt, moderate 30 kt,
  severe 45 kt);
- spectra as the shaping filters ``H_u(s) ~ 1 / (1 + T_u s)`` and
  ``H_v,w(s) ~ (1 + sqrt(3) T s) / (1 + T s) ** 2`` with ``T = L / V`` (Taylor's frozen
  turbulence carried past the vehicle at airspeed ``V``).

Each filter is discretized exactly (the matrix exponential of its state space and the
discrete noise that keeps the stationary covariance), and scaled so that its output has the
specification's standard deviation whatever the step: the statistics do not depend on the
vehicle's tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from quadpayload.firmware_params.validate import check_positive

FT_M = 0.3048
#: MIL-F-8785C's low-altitude model holds from 10 ft up to 1000 ft.
MIN_ALTITUDE_M = 10 * FT_M
MAX_ALTITUDE_M = 1000 * FT_M
#: The frozen-turbulence transport speed never drops below this (a hovering vehicle in calm
#: mean air), m/s.
MIN_AIRSPEED_M_S = 1.0
#: ISA sea-level air density, kg/m^3.
AIR_DENSITY_KG_M3 = 1.225


@dataclass(frozen=True)
class DrydenScales:
    """Scale lengths (m) and intensities (m/s) of the three gust components."""

    length_u_m: float
    length_v_m: float
    length_w_m: float
    sigma_u_m_s: float
    sigma_v_m_s: float
    sigma_w_m_s: float


def dryden_scales(altitude_m: float, w20_m_s: float) -> DrydenScales:
    """MIL-F-8785C low-altitude scale lengths and intensities.

    Parameters
    ----------
    altitude_m
        Height above ground, m; clamped to the model's 10 ft .. 1000 ft.
    w20_m_s
        Wind speed at 20 ft, m/s (0: no turbulence).
    """
    if not (math.isfinite(altitude_m) and math.isfinite(w20_m_s) and w20_m_s >= 0):
        raise ValueError(f"altitude and W20 must be finite, W20 >= 0; got {altitude_m}, {w20_m_s}")
    h_ft = min(max(altitude_m, MIN_ALTITUDE_M), MAX_ALTITUDE_M) / FT_M
    k = 0.177 + 0.000823 * h_ft
    l_uv = h_ft / k**1.2 * FT_M
    sigma_w = 0.1 * w20_m_s
    sigma_uv = sigma_w / k**0.4
    return DrydenScales(l_uv, l_uv, h_ft * FT_M, sigma_uv, sigma_uv, sigma_w)


def _sqrtm_psd(m: np.ndarray) -> np.ndarray:
    """A square root G of a symmetric positive semi-definite matrix (G G^T = m)."""
    w, v = np.linalg.eigh(0.5 * (m + m.T))
    return v @ np.diag(np.sqrt(np.clip(w, 0.0, None)))


def _blocks(time_constants_s: tuple[float, float, float]):
    """Continuous state space of the three shaping filters, each output at variance 1:
    u: 1 / (1 + T s); v, w: (1 + sqrt(3) T s) / (1 + T s)^2 (controllable form).
    Returns (A, stationary covariance P, output map C) of the 5-state system."""
    A, P, C = np.zeros((5, 5)), np.zeros((5, 5)), np.zeros((3, 5))
    tu, tv, tw = time_constants_s
    A[0, 0], P[0, 0], C[0, 0] = -1.0 / tu, 1.0, 1.0
    for row, blk, t in ((1, slice(1, 3), tv), (2, slice(3, 5), tw)):
        a = np.array([[0.0, 1.0], [-1.0 / t**2, -2.0 / t]])
        b = np.array([[0.0], [1.0]])
        c = np.array([1.0 / t**2, math.sqrt(3.0) / t])
        p = linalg.solve_continuous_lyapunov(a, -b @ b.T)
        A[blk, blk], P[blk, blk], C[row, blk] = a, p, c / math.sqrt(float(c @ p @ c))
    return A, P, C


class DrydenTurbulence:
    """Gust velocities (u along the mean wind, v across it, w vertical), m/s.

    The filters start in their stationary distribution, so the first gust is already a sample
    of the specified intensity (no warm-up transient); each step length gets its exact
    discretization (cached), so steps of any length continue one process.

    Parameters
    ----------
    w20_m_s
        Wind speed at 20 ft (sets the intensities), m/s; 0 gives no gusts.
    airspeed_m_s
        Transport speed of the frozen turbulence, m/s (raised to ``MIN_AIRSPEED_M_S``).
    rng
        The noise source (one per model keeps runs deterministic for a seed).
    altitude_m
        Initial height above ground, m.
    """

    #: Re-discretize when the altitude has moved this far from the one in use, m.
    ALTITUDE_REFRESH_M = 0.5

    def __init__(
        self,
        w20_m_s: float,
        airspeed_m_s: float,
        rng: np.random.Generator,
        altitude_m: float = MIN_ALTITUDE_M,
    ) -> None:
        check_positive("airspeed_m_s", airspeed_m_s, ValueError, allow_zero=True)
        self.w20_m_s = float(w20_m_s)
        self.airspeed_m_s = max(float(airspeed_m_s), MIN_AIRSPEED_M_S)
        self._rng = rng
        self._altitude_m = math.nan
        self._state: np.ndarray | None = None
        self.set_altitude(altitude_m)

    @property
    def scales(self) -> DrydenScales:
        return self._scales

    def set_altitude(self, altitude_m: float) -> None:
        """Follow the vehicle's height (the scale lengths grow with it)."""
        h = min(max(float(altitude_m), MIN_ALTITUDE_M), MAX_ALTITUDE_M)
        if abs(h - self._altitude_m) < self.ALTITUDE_REFRESH_M:
            return
        self._altitude_m = h
        sc = self._scales = dryden_scales(h, self.w20_m_s)
        v = self.airspeed_m_s
        self._A, self._P, C = _blocks((sc.length_u_m / v, sc.length_v_m / v, sc.length_w_m / v))
        self._C = C * np.array([[sc.sigma_u_m_s], [sc.sigma_v_m_s], [sc.sigma_w_m_s]])
        self._S0 = _sqrtm_psd(self._P)
        self._discrete: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def _discretized(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        d = self._discrete.get(dt_s)
        if d is None:
            Ad = linalg.expm(self._A * dt_s)
            # The discrete noise that keeps the stationary covariance P exactly.
            d = self._discrete[dt_s] = (Ad, _sqrtm_psd(self._P - Ad @ self._P @ Ad.T))
        return d

    def step(self, dt_s: float) -> np.ndarray:
        """Advance ``dt_s`` seconds; the gust (u, v, w), m/s."""
        if self.w20_m_s == 0.0:
            return np.zeros(3)
        check_positive("dt_s", dt_s, ValueError)
        n = self._rng.standard_normal(5)
        if self._state is None:
            self._state = self._S0 @ n
        else:
            Ad, G = self._discretized(dt_s)
            self._state = Ad @ self._state + G @ n
        return self._C @ self._state


def gust_to_world(gust_uvw_m_s: np.ndarray, mean_wind_nwu_m_s: np.ndarray) -> np.ndarray:
    """The gust components in world NWU: u along the mean wind's horizontal direction (north
    when there is none), v 90 degrees to its left, w up."""
    mx, my = float(mean_wind_nwu_m_s[0]), float(mean_wind_nwu_m_s[1])
    r = math.hypot(mx, my)
    cx, cy = (mx / r, my / r) if r > 1e-9 else (1.0, 0.0)
    u, v, w = (float(g) for g in gust_uvw_m_s)
    return np.array([u * cx - v * cy, u * cy + v * cx, w])


def drag_force_n(cda_m2: float, air_velocity_m_s: np.ndarray) -> np.ndarray:
    """Quadratic drag ``0.5 rho CdA |v| v``, N, for the air's velocity relative to the body."""
    v = np.asarray(air_velocity_m_s, dtype=float)
    return 0.5 * AIR_DENSITY_KG_M3 * cda_m2 * float(np.linalg.norm(v)) * v
