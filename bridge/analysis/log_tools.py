"""Metrics and paper-style figures from a flight's log directory.

A log directory (written by ``quadpayload fly --log DIR``) holds ``internals.csv`` and
``events.jsonl`` (:mod:`quadpayload.bridge.flight.internals_log`) and ``flight.tlog``
(:mod:`quadpayload.sim.wire.tlog`). The metrics are computed from the internals alone (pure
functions of the arrays), so the same code scores the in-process paper simulation and a flight
through the bridge.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.flight.estimator_log import ESTIMATOR_FILE
from quadpayload.bridge.flight.internals_log import (
    EVENTS_FILE,
    INTERNALS_FILE,
    read_events,
    read_internals,
)
from quadpayload.sim.plant.state import PAYLOAD_POSITION

log = logging.getLogger(__name__)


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


def mission_kind(data: Mapping[str, np.ndarray], events: list[dict[str, Any]]) -> str:
    """``step`` or the mission named at engagement; else ``step`` if x_d never moves."""
    for e in events:
        if e.get("event") == "engaged" and e.get("mission"):
            return str(e["mission"])
    p_d = data["x_d"][:, PAYLOAD_POSITION]
    return "step" if np.all(p_d == p_d[-1]) else "trajectory"


def flight_metrics(data: Mapping[str, np.ndarray], kind: str) -> dict[str, Any]:
    """The paper report's metrics of a logged flight (:mod:`quadpayload.bridge.analysis.metrics`).

    A step is scored with :func:`quadpayload.bridge.analysis.metrics.step_metrics` (start: the
    payload's first logged position; target: the last desired position); any other mission with
    :func:`quadpayload.bridge.analysis.metrics.tracking_metrics`.
    """
    from quadpayload.bridge.analysis import metrics

    t, x, x_d = data["t_s"], data["x"], data["x_d"]
    du = np.nan_to_num(data["du"], nan=0.0)
    if kind == "step":
        m = metrics.step_metrics(t, x, data["omega"], data["saturated"], du, x[0, PAYLOAD_POSITION],
                                 x_d[-1, PAYLOAD_POSITION])  # fmt: skip
    else:
        p, p_d = x[:, PAYLOAD_POSITION], x_d[:, PAYLOAD_POSITION]
        m = metrics.tracking_metrics(t, p, p_d, data["omega"], data["saturated"])
    return {k: (math.nan if v is None else v) for k, v in m.to_dict().items()}


def summarize(log_dir: str | Path, truth_tlog: str | Path | None = None) -> dict[str, Any]:
    """Every metric of a log directory: the paper report's, latency, gain swaps, the end.

    With ``truth_tlog`` (the vehicle's own ``.tlog`` of a ``--truth`` run) the tracking
    figures come from the true payload, and an ``estimation`` block scores the estimator's
    log (``estimator.csv``) against the truth
    (:mod:`quadpayload.bridge.analysis.estimation_score`).
    """
    log_dir = Path(log_dir)
    data = read_internals(log_dir / INTERNALS_FILE)
    events_path = log_dir / EVENTS_FILE
    events = read_events(events_path) if events_path.exists() else []
    t = data["t_s"]
    kind = mission_kind(data, events)
    truth = None
    if truth_tlog is not None:
        from quadpayload.bridge.analysis import estimation_score as score

        truth = score.read_truth(truth_tlog)
        t0 = next((e.get("vehicle_t0_s") for e in events if e.get("event") == "engaged"), None)
        if t0 is None:
            raise score.TruthError(
                f"{events_path}: no engagement with its vehicle time "
                "(vehicle_t0_s): cannot line the flight up with the truth"
            )
        data = score.true_internals(data, truth, float(t0))
    out: dict[str, Any] = {
        "mission": kind,
        "steps": int(len(t)),
        "duration_s": float(t[-1] - t[0]),
        "rate_hz": float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else 0.0,
    }
    out.update(flight_metrics(data, kind))
    out.update(latency_metrics(data["latency_s"]))
    out["gain_swaps"] = int(sum(e.get("event") == "gains_swapped" for e in events))
    ends = [e for e in events if e.get("event") == "end"]
    out["end_reason"] = ends[-1].get("reason", "") if ends else ""
    engaged = [e for e in events if e.get("event") == "engaged"]
    out["state_source"] = engaged[-1].get("state_source", "truth") if engaged else ""
    est_path = log_dir / ESTIMATOR_FILE
    if truth is not None and est_path.exists():
        from quadpayload.bridge.analysis import estimation_score as score
        from quadpayload.bridge.flight.estimator_log import read_estimator_log

        out["estimation"] = score.estimation_metrics(read_estimator_log(est_path), truth)
    return out


def format_table(summary: Mapping[str, Any]) -> str:
    """The summary as an aligned two-column text table (metric, value with unit)."""
    flat: dict[str, Any] = {}
    for key, value in summary.items():
        if isinstance(value, Mapping):
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    summary = flat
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
    for ax, i, label in zip(axes, PAYLOAD_POSITION, ("x_P", "y_P", "z_P"), strict=True):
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
