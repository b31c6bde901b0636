"""The estimate against the truth, with its 3-sigma band: ``quadpayload log plot DIR --truth``.

One figure per group the issue scores (payload position, cable angles, cable rates): for each
component the estimate the law got (``estimator.csv``), the band ``xhat +- 3 std`` the filter
claimed, and, with the vehicle's own ``.tlog``, the true state at the same vehicle instants.
The fraction of steps whose truth lies inside the band is returned beside the paths, so a
reader (or a test) can check the picture says what the filter claims.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from quadpayload.sim.plant.state import (
    ALPHA,
    CABLE_ANGLES,
    CABLE_RATES,
    PAYLOAD_POSITION,
    STATE_NAMES,
)

ESTIMATOR_FILE = "estimator.csv"
#: Figure file -> (its title, the state indices it draws, their unit).
GROUPS: dict[str, tuple[str, tuple[int, ...], str]] = {
    "estimate_payload_position.png": ("payload position", tuple(PAYLOAD_POSITION), "m"),
    "estimate_cable_angles.png": ("cable angles", tuple(CABLE_ANGLES), "rad"),
    "estimate_cable_rates.png": ("cable rates", tuple(CABLE_RATES), "rad/s"),
}
#: The band's half-width in standard deviations.
SIGMAS = 3.0


def in_band_fraction(xhat: np.ndarray, std: np.ndarray, x_true: np.ndarray) -> float:
    """Share of the finite samples whose truth is within ``SIGMAS`` std of the estimate."""
    ok = np.isfinite(xhat) & np.isfinite(std) & np.isfinite(x_true)
    if not np.any(ok):
        return float("nan")
    inside = np.abs(x_true[ok] - xhat[ok]) <= SIGMAS * std[ok]
    return float(np.mean(inside))


def plot_estimate(
    log_dir: str | Path, truth_tlog: str | Path | None = None, out_dir: str | Path | None = None
) -> tuple[list[Path], dict[str, float]]:
    """Draw the estimate (and the truth, if given) with the 3-sigma band; return the figure
    paths and, with a truth, the in-band fraction per state name (``xP``, ``alpha``, ...).

    Nothing is drawn for a log without ``estimator.csv`` (a flight on the truth).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadpayload.bridge.analysis.estimation_score import read_truth
    from quadpayload.bridge.flight.estimator_log import read_estimator_log

    log_dir = Path(log_dir)
    if not (log_dir / ESTIMATOR_FILE).exists():
        return [], {}
    out_dir = Path(out_dir) if out_dir else log_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    est = read_estimator_log(log_dir / ESTIMATOR_FILE)
    t = est["t_s"] - est["t_s"][0]
    x_true = read_truth(truth_tlog).at(est["t_vehicle_s"]) if truth_tlog else None
    offsets = {ALPHA: np.pi / 2}  # alpha hangs at pi/2: draw its swing
    paths: list[Path] = []
    fractions: dict[str, float] = {}
    for name, (title, indices, unit) in GROUPS.items():
        fig, axes = plt.subplots(len(indices), 1, sharex=True, figsize=(7, 2.1 * len(indices)))
        for ax, i in zip(np.atleast_1d(axes), indices, strict=True):
            off = offsets.get(i, 0.0)
            xh, sd = est["xhat"][:, i] - off, est["std"][:, i]
            ax.fill_between(t, xh - SIGMAS * sd, xh + SIGMAS * sd, alpha=0.25, linewidth=0,
                            label=rf"estimate $\pm{SIGMAS:g}\sigma$")  # fmt: skip
            ax.plot(t, xh, linewidth=1.0, label="estimate")
            if x_true is not None:
                ax.plot(t, x_true[:, i] - off, "k--", linewidth=0.8, label="truth")
                fractions[STATE_NAMES[i]] = in_band_fraction(est["xhat"][:, i], sd, x_true[:, i])
            label = STATE_NAMES[i] + (r" - $\pi/2$" if off else "")
            ax.set_ylabel(f"{label} [{unit}]")
            ax.grid(True)
        first = np.atleast_1d(axes)[0]
        first.set_title(f"{title}: estimate" + (" vs truth" if x_true is not None else ""))
        first.legend(loc="upper right", fontsize=8)
        np.atleast_1d(axes)[-1].set_xlabel("t [s]")
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths, fractions
