"""Metrics and paper-style figures from a flight's log directory.

A log directory (written by ``quadpayload fly --log DIR``) holds ``internals.csv`` and
``events.jsonl`` (:mod:`bridge.internals_log`) and ``flight.tlog`` (:mod:`bridge.tlog`).
The metrics are computed from the internals alone (pure functions of the arrays), so the
same code scores the in-process paper simulation and a flight through the bridge.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .internals_log import EVENTS_FILE, INTERNALS_FILE, read_events, read_internals

log = logging.getLogger(__name__)

#: Payload within this distance of the reference counts as settled, m.
SETTLE_TOLERANCE_M = 0.02
_POS = [0, 2, 4]


def latency_metrics(latency_s: np.ndarray) -> dict[str, float]:
    """Median, 99th percentile and maximum loop latency, ms (NaN entries ignored)."""
    lat = np.asarray(latency_s, dtype=float)
    lat = lat[np.isfinite(lat)]
    if lat.size == 0:
        return {"latency_median_ms": math.nan, "latency_p99_ms": math.nan,
                "latency_max_ms": math.nan}  # fmt: skip
    return {
        "latency_median_ms": float(np.median(lat) * 1e3),
        "latency_p99_ms": float(np.percentile(lat, 99) * 1e3),
        "latency_max_ms": float(lat.max() * 1e3),
    }


def tracking_metrics(
    t_s: np.ndarray, x: np.ndarray, x_d: np.ndarray, tolerance_m: float = SETTLE_TOLERANCE_M
) -> dict[str, float]:
    """Payload tracking metrics of a trajectory (paper frame, SI).

    Parameters
    ----------
    t_s
        Times (n), s.
    x, x_d
        States and desired states (n x 16).
    tolerance_m
        Settling band around the reference, m.

    Returns
    -------
    dict
        ``final_error_m`` (at the last step), ``max_error_m``, ``rms_error_m``,
        ``settling_time_s`` (from the first step until the error stays within the band;
        NaN if it never does), ``rise_time_s`` (10 % -> 90 % of the initial error removed;
        NaN if the initial error is within the band), ``overshoot_pct`` (largest excursion
        past the final reference along the initial error, % of the initial error),
        ``max_alpha_dev_rad``, ``max_beta_rad`` (cable swing from hanging),
        ``rms_attitude_rate_rad_s``, ``max_tilt_rad``.
    """
    t = np.asarray(t_s, dtype=float)
    p, p_d = x[:, _POS], x_d[:, _POS]
    err = np.linalg.norm(p - p_d, axis=1)
    e0 = err[0]
    outside = np.nonzero(err > tolerance_m)[0]
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == len(err) - 1:
        settling = math.nan
    else:
        settling = float(t[outside[-1] + 1] - t[0])
    rise = overshoot = math.nan
    if e0 > tolerance_m:
        reached_10 = np.nonzero(err <= 0.9 * e0)[0]
        reached_90 = np.nonzero(err <= 0.1 * e0)[0]
        if reached_10.size and reached_90.size:
            rise = float(t[reached_90[0]] - t[reached_10[0]])
        direction = (p_d[-1] - p[0]) / np.linalg.norm(p_d[-1] - p[0])
        beyond = (p - p_d[-1]) @ direction
        overshoot = float(max(beyond.max(), 0.0) / e0 * 100.0)
    rates = x[:, [11, 13, 15]]
    return {
        "final_error_m": float(err[-1]),
        "max_error_m": float(err.max()),
        "rms_error_m": float(np.sqrt(np.mean(err**2))),
        "settling_time_s": settling,
        "rise_time_s": rise,
        "overshoot_pct": overshoot,
        "max_alpha_dev_rad": float(np.max(np.abs(x[:, 6] - math.pi / 2))),
        "max_beta_rad": float(np.max(np.abs(x[:, 8]))),
        "rms_attitude_rate_rad_s": float(np.sqrt(np.mean(np.sum(rates**2, axis=1)))),
        "max_tilt_rad": float(np.max(np.hypot(x[:, 10], x[:, 12]))),
    }


def input_metrics(omega_rad_s: np.ndarray) -> dict[str, float]:
    """Rotor-speed extremes and the largest change between two control steps, rad/s."""
    w = np.asarray(omega_rad_s, dtype=float)
    jump = float(np.max(np.abs(np.diff(w, axis=0)))) if len(w) > 1 else 0.0
    return {"max_rotor_rad_s": float(w.max()), "min_rotor_rad_s": float(w.min()),
            "max_rotor_step_rad_s": jump}  # fmt: skip


def summarize(log_dir: str | Path) -> dict[str, Any]:
    """Every metric of a log directory: tracking, inputs, latency, gain swaps, how it ended."""
    log_dir = Path(log_dir)
    data = read_internals(log_dir / INTERNALS_FILE)
    events_path = log_dir / EVENTS_FILE
    events = read_events(events_path) if events_path.exists() else []
    t = data["t_s"]
    out: dict[str, Any] = {
        "steps": int(len(t)),
        "duration_s": float(t[-1] - t[0]),
        "rate_hz": float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else 0.0,
    }
    out.update(tracking_metrics(t, data["x"], data["x_d"]))
    out.update(input_metrics(data["omega"]))
    out.update(latency_metrics(data["latency_s"]))
    out["gain_swaps"] = int(sum(e.get("event") == "gains_swapped" for e in events))
    ends = [e for e in events if e.get("event") == "end"]
    out["end_reason"] = ends[-1].get("reason", "") if ends else ""
    return out


_UNITS = {"_m": "m", "_s": "s", "_pct": "%", "_rad": "rad", "_rad_s": "rad/s", "_ms": "ms",
          "_hz": "Hz"}  # fmt: skip


def format_table(summary: Mapping[str, Any]) -> str:
    """The summary as an aligned two-column text table (metric, value with unit)."""
    width = max(len(k) for k in summary)
    lines = []
    for key, value in summary.items():
        if isinstance(value, float):
            text = "n/a" if math.isnan(value) else f"{value:.4g}"
        else:
            text = str(value)
        lines.append(f"{key:<{width}}  {text}")
    return "\n".join(lines) + "\n"


def plot(log_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Draw the paper-style figures of a log as PNG files; return their paths.

    Figures: payload position against the reference (x, y, z), cable angles, Euler angles and
    their rates, rotor speeds (with gain swaps marked), and the loop-latency histogram.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log_dir = Path(log_dir)
    out_dir = Path(out_dir) if out_dir else log_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    d = read_internals(log_dir / INTERNALS_FILE)
    t = d["t_s"] - d["t_s"][0]
    swaps = t[np.nonzero(np.diff(d["gains"]))[0] + 1]
    paths = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
    for ax, i, label in zip(axes, _POS, ("x_P", "y_P", "z_P"), strict=True):
        ax.plot(t, d["x"][:, i], label="payload")
        ax.plot(t, d["x_d"][:, i], "--", label="reference")
        ax.set_ylabel(f"${label}$ [m]")
        ax.grid(True)
    axes[0].legend()
    axes[-1].set_xlabel("t [s]")
    save(fig, "payload_position.png")

    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 4.5))
    axes[0].plot(t, d["x"][:, 6] - math.pi / 2)
    axes[0].set_ylabel(r"$\alpha - \pi/2$ [rad]")
    axes[1].plot(t, d["x"][:, 8])
    axes[1].set_ylabel(r"$\beta$ [rad]")
    for ax in axes:
        ax.grid(True)
    axes[-1].set_xlabel("t [s]")
    save(fig, "cable_angles.png")

    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    for i, label in zip((10, 12, 14), (r"\phi", r"\theta", r"\psi"), strict=True):
        axes[0].plot(t, d["x"][:, i], label=f"${label}$")
        axes[1].plot(t, d["x"][:, i + 1], label=rf"$\dot{label}$")
    axes[0].set_ylabel("Euler angles [rad]")
    axes[1].set_ylabel("Euler-angle rates [rad/s]")
    for ax in axes:
        ax.legend(loc="upper right")
        ax.grid(True)
    axes[-1].set_xlabel("t [s]")
    save(fig, "attitude.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for i in range(4):
        ax.plot(t, d["omega"][:, i], label=rf"$\omega_{i + 1}$")
    for ts in swaps:
        ax.axvline(ts, color="k", linestyle=":", linewidth=1)
    ax.set_ylabel("rotor speed [rad/s]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper right")
    ax.grid(True)
    save(fig, "rotor_speeds.png")

    lat = d["latency_s"][np.isfinite(d["latency_s"])] * 1e3
    if lat.size:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.hist(lat, bins=60)
        ax.set_xlabel("loop latency [ms] (telemetry in -> command out)")
        ax.set_ylabel("steps")
        ax.set_yscale("log")
        save(fig, "latency.png")
    return paths
