"""Scoring a flight against the truth: the vehicle's own ``.tlog`` holds what really happened.

The simulated vehicle with ``--truth`` sends PAYLOAD_STATE (payload position and velocity,
cable angles and rates, at the physics instant) and logs every packet in its ``.tlog``
(``quadpayload sim --log``). The truth of the quad's attitude is HIL_STATE_QUATERNION where
the vehicle logs it (PX4's simulator ground truth); otherwise ``attitude_rms_rad`` is taken
against the vehicle's ATTITUDE and the block says so (``attitude_truth``): on a noisy
vehicle that is PX4's estimate, so the figure is then its noise floor, not the estimator's
error, and the NEES leaves the attitude out.

Pure functions of arrays, plus :func:`read_truth` (the file). The estimate is the one the law
got, at the instant its command applied (``estimator.csv``'s ``t_vehicle_s``); the truth is
interpolated there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    CABLE_ANGLES,
    CABLE_RATES,
    DALPHA,
    DBETA,
    DXP,
    DYP,
    DZP,
    EULER_ANGLES,
    N_STATES,
    PAYLOAD_POSITION,
    PHI,
    PSI,
    STATE_NAMES,
    THETA,
    XP,
    YP,
    ZP,
)

#: Two-sided band of the NEES that a consistent filter's samples fall in 95 % of the time.
NEES_BAND_PROBABILITY = 0.95


class TruthError(QuadPayloadError, ValueError):
    """The truth log cannot be read or holds no truth (names the file and what is missing)."""


@dataclass(frozen=True)
class Truth:
    """The true state over time (vehicle clock), NaN where the log does not say.

    Attributes
    ----------
    t_s
        Sample times, s (increasing).
    x
        States (n x 16, paper order and frame); attitude rates are NaN.
    attitude_source
        ``HIL_STATE_QUATERNION``, ``ATTITUDE`` or ``""`` (no attitude).
    """

    t_s: np.ndarray
    x: np.ndarray
    attitude_source: str

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """States at ``t_s`` (linear interpolation; NaN outside the logged span)."""
        t_s = np.asarray(t_s, dtype=float)
        out = np.full((t_s.size, N_STATES), np.nan)
        inside = (t_s >= self.t_s[0]) & (t_s <= self.t_s[-1])
        for i in range(N_STATES):
            col = self.x[:, i]
            if i == PSI:
                col = np.unwrap(col)
            if np.all(np.isnan(col)):
                continue
            out[inside, i] = np.interp(t_s[inside], self.t_s, col)
        return out


def read_truth(tlog: str | Path) -> Truth:
    """The truth in a vehicle's ``.tlog`` (PAYLOAD_STATE; HIL_STATE_QUATERNION or ATTITUDE).

    Raises
    ------
    TruthError
        If the file cannot be read or has no PAYLOAD_STATE (the vehicle ran without --truth).
    """
    from pymavlink import mavutil

    from quadpayload.bridge.flight.connection import project_dialect

    path = Path(tlog)
    if not path.is_file():
        raise TruthError(f"truth log {path}: no such file")
    try:
        conn = mavutil.mavlink_connection(str(path), dialect=project_dialect())
    except (OSError, ValueError) as exc:
        raise TruthError(f"truth log {path}: {exc}") from None
    payload: dict[int, list[float]] = {}
    attitude: dict[str, dict[int, tuple[float, float, float]]] = {
        "HIL_STATE_QUATERNION": {}, "ATTITUDE": {}}  # fmt: skip
    types = ["PAYLOAD_STATE", *attitude]
    try:
        while True:
            msg = conn.recv_match(type=types)
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "PAYLOAD_STATE":
                payload[int(msg.time_usec)] = [msg.x, msg.vx, -msg.y, -msg.vy, -msg.z, -msg.vz,
                                               msg.alpha, msg.alpha_rate, msg.beta,
                                               msg.beta_rate]  # fmt: skip
            elif kind == "HIL_STATE_QUATERNION":
                from quadpayload.bridge.flight.sensor_inputs import euler_from_quaternion

                attitude[kind][int(msg.time_usec)] = euler_from_quaternion(msg.attitude_quaternion)
            else:
                attitude[kind][int(msg.time_boot_ms) * 1000] = (msg.roll, msg.pitch, msg.yaw)
    finally:
        conn.close()
    if not payload:
        raise TruthError(f"truth log {path}: no PAYLOAD_STATE (run the vehicle with --truth "
                         "and --log FILE.tlog)")  # fmt: skip
    t_us = np.array(sorted(payload))
    x = np.full((t_us.size, N_STATES), np.nan)
    rows = np.array([payload[t] for t in t_us], dtype=float)
    for col, idx in enumerate((XP, DXP, YP, DYP, ZP, DZP, ALPHA, DALPHA, BETA, DBETA)):
        x[:, idx] = rows[:, col]
    source = next((k for k in attitude if attitude[k]), "")
    if source:
        at_us = np.array(sorted(attitude[source]))
        eul = np.array([attitude[source][t] for t in at_us], dtype=float)
        for col, idx, sign in ((0, PHI, 1.0), (1, THETA, -1.0), (2, PSI, -1.0)):
            series = np.unwrap(eul[:, col]) if idx == PSI else eul[:, col]
            x[:, idx] = sign * np.interp(t_us, at_us, series, left=np.nan, right=np.nan)
    return Truth(t_us * 1e-6, x, source)


def _rms(a: np.ndarray) -> float:
    a = a[np.all(np.isfinite(a), axis=1)] if a.ndim == 2 else a[np.isfinite(a)]
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else math.nan


def _peak(a: np.ndarray) -> float:
    a = np.abs(a[np.isfinite(a)])
    return float(a.max()) if a.size else math.nan


def estimation_metrics(est: dict[str, np.ndarray], truth: Truth,
                       after_s: float = 0.0) -> dict[str, Any]:  # fmt: skip
    """The ``estimation`` block: error RMS and peak per group, NEES consistency, drops.

    Parameters
    ----------
    est
        :func:`quadpayload.bridge.flight.estimator_log.read_estimator_log`.
    truth
        :func:`read_truth`.
    after_s
        Only steps from this mission time on are scored, s.
    """
    from quadpayload.bridge.flight.estimator_log import SCORED_INDEX

    sel = est["t_s"] >= after_s
    t_v = est["t_vehicle_s"][sel]
    xhat = est["xhat"][sel]
    x_true = truth.at(t_v)
    e = xhat - x_true
    e[:, PSI] = (e[:, PSI] + math.pi) % (2 * math.pi) - math.pi
    pos = np.linalg.norm(e[:, list(PAYLOAD_POSITION)], axis=1)
    out: dict[str, Any] = {
        "steps_scored": int(np.all(np.isfinite(e[:, list(PAYLOAD_POSITION)]), axis=1).sum()),
        "payload_position_rms_m": _rms(pos),
        "payload_position_peak_m": _peak(pos),
        "cable_angle_rms_rad": _rms(e[:, list(CABLE_ANGLES)]),
        "cable_angle_peak_rad": _peak(e[:, list(CABLE_ANGLES)]),
        "cable_rate_rms_rad_s": _rms(e[:, list(CABLE_RATES)]),
        "cable_rate_peak_rad_s": _peak(e[:, list(CABLE_RATES)]),
        "attitude_rms_rad": _rms(e[:, list(EULER_ANGLES)]),
        "attitude_peak_rad": _peak(e[:, list(EULER_ANGLES)]),
        "attitude_truth": (
            truth.attitude_source
            if truth.attitude_source != "ATTITUDE"
            else "ATTITUDE (the vehicle's estimate, not the truth)"
        ),  # fmt: skip
    }
    # NEES over the scored components the truth knows (all of them, or all but attitude).
    exact_attitude = truth.attitude_source == "HIL_STATE_QUATERNION"
    known = [i for i, idx in enumerate(SCORED_INDEX) if np.any(np.isfinite(x_true[:, idx]))
             and (exact_attitude or idx not in EULER_ANGLES)]  # fmt: skip
    cov = est["cov"][sel][:, known][:, :, known]
    err = e[:, [SCORED_INDEX[i] for i in known]]
    ok = np.all(np.isfinite(err), axis=1)
    nees = np.full(len(err), np.nan)
    for i in np.nonzero(ok)[0]:
        try:
            nees[i] = float(err[i] @ np.linalg.solve(cov[i], err[i]))
        except np.linalg.LinAlgError:
            pass
    dof = len(known)
    lo, hi = chi2.ppf([(1 - NEES_BAND_PROBABILITY) / 2, (1 + NEES_BAND_PROBABILITY) / 2], dof)
    valid = np.isfinite(nees)
    out["nees_components"] = [STATE_NAMES[SCORED_INDEX[i]] for i in known]
    out["nees_mean"] = float(np.mean(nees[valid])) if valid.any() else math.nan
    out["nees_in_band_fraction"] = (float(np.mean((nees[valid] >= lo) & (nees[valid] <= hi)))
                                    if valid.any() else math.nan)  # fmt: skip
    out["nees_band"] = [float(lo), float(hi)]
    out["outliers_dropped"] = int(est["outliers_dropped"][-1])
    out["gated"] = int(est["gated"][-1])
    out["late"] = int(est["late"][-1])
    return out


def true_internals(data: dict[str, np.ndarray], truth: Truth, vehicle_t0_s: float) -> dict:
    """``internals.csv`` arrays with the payload position and velocity and cable state
    replaced by the truth at each step's vehicle time (mission time + ``vehicle_t0_s``), so
    the tracking figures score what the payload really did."""
    out = dict(data)
    x = np.array(data["x"], dtype=float)
    xt = truth.at(data["t_s"] + vehicle_t0_s)
    cols = [XP, DXP, YP, DYP, ZP, DZP, ALPHA, DALPHA, BETA, DBETA]
    have = np.all(np.isfinite(xt[:, cols]), axis=1)
    if not have.any():
        raise TruthError("the truth log does not cover the flight (no PAYLOAD_STATE in the "
                         "flight's time span: is it the same vehicle run?)")  # fmt: skip
    x[np.ix_(have, cols)] = xt[np.ix_(have, cols)]
    out["x"] = x
    return out
