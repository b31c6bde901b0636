"""``estimator.csv``: the estimator's state, uncertainty and innovations, one row per step.

Columns (paper frame and order, SI units)::

    t_s                  mission time of the step (as in internals.csv)
    t_vehicle_s          the instant the estimate is for (where the command applies), vehicle s
    horizon_s            where the fused readings end, vehicle s
    xhat_<state> (16)    the estimate the law got
    std_<state> (16)     its standard deviations
    cov_<i>_<j> (55)     covariance of the scored components SCORED (upper triangle)
    nis_<sensor> (4)     normalized innovation squared of each sensor's readings fused in
                         this step (the last one; NaN when none)
    inn_<sensor>_<k>     that reading's innovation (position 6, attitude 6, cable 2, imu 3)
    fused, gated, refused, late, outliers_dropped    totals so far
    fusion_delay_s       how far the horizon trails "now"

``SCORED`` are the components the truth can score: payload position, cable angles and rates,
Euler angles. Rows are flushed at least every 0.1 s, like internals.csv.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.flight.csv_log import CsvLog, read_csv_log
from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import STATE_NAMES

log = logging.getLogger(__name__)

ESTIMATOR_FILE = "estimator.csv"
SENSORS = (("position", 6), ("attitude", 6), ("cable", 2), ("imu", 3))
#: Scored state components (names from the state layout), in NEES order.
SCORED: tuple[str, ...] = ("xP", "yP", "zP", "alpha", "beta", "dalpha", "dbeta",
                           "phi", "theta", "psi")  # fmt: skip
SCORED_INDEX = tuple(STATE_NAMES.index(n) for n in SCORED)
_PAIRS = [(i, j) for i in range(len(SCORED)) for j in range(i, len(SCORED))]

COLUMNS: tuple[str, ...] = (
    "t_s", "t_vehicle_s", "horizon_s",
    *(f"xhat_{n}" for n in STATE_NAMES),
    *(f"std_{n}" for n in STATE_NAMES),
    *(f"cov_{SCORED[i]}_{SCORED[j]}" for i, j in _PAIRS),
    *(f"nis_{s}" for s, _ in SENSORS),
    *(f"inn_{s}_{k}" for s, m in SENSORS for k in range(m)),
    "fused", "gated", "refused", "late", "outliers_dropped", "fusion_delay_s",
)  # fmt: skip


class EstimatorLogError(QuadPayloadError, ValueError):
    """An estimator log cannot be read (names the file and what is wrong)."""


class EstimatorLog(CsvLog):
    """Writes ``estimator.csv``."""

    def __init__(self, path: str | Path, flush_interval_s: float = 0.1) -> None:
        super().__init__(path, COLUMNS, flush_interval_s)

    def write(self, t_s: float, est: Any, estimator: Any) -> None:
        """One row: mission time, the :class:`Estimate` given to the law, the filter's state."""
        idx = np.array(SCORED_INDEX)
        block = est.P[np.ix_(idx, idx)]
        row = [t_s, est.t_s, est.horizon_s, *est.x, *est.std]
        row += [block[i, j] for i, j in _PAIRS]
        nis = estimator.last_step_nis
        inn: list[float] = []
        for name, m in SENSORS:
            st = estimator.sensors.get(name)
            row.append(nis.get(name, float("nan")))
            if name in nis and st is not None and st.last_innovation is not None:
                inn.extend(st.last_innovation[:m])
                inn.extend([float("nan")] * (m - len(st.last_innovation[:m])))
            else:
                inn.extend([float("nan")] * m)
        c = estimator.counters
        row += inn
        row += [c.fused, c.gated, c.nonfinite + c.out_of_range + c.invalid, c.late,
                c.outliers_dropped, estimator.fusion_delay_s]  # fmt: skip
        self.write_row([f"{float(v):.9g}" for v in row])


def read_estimator_log(path: str | Path) -> dict[str, np.ndarray]:
    """Column name -> array, plus ``xhat``, ``std`` (n x 16) and ``cov`` (n x 10 x 10).

    Raises
    ------
    EstimatorLogError
        Missing file, unexpected header, no rows, or a cell that is not a number.
    """
    data = read_csv_log(path, COLUMNS, EstimatorLogError, "an estimator log",
                        "no steps logged")  # fmt: skip
    out = {name: data[:, i] for i, name in enumerate(COLUMNS)}
    out["xhat"] = data[:, 3:19]
    out["std"] = data[:, 19:35]
    n = len(SCORED)
    cov = np.zeros((len(data), n, n))
    for c, (i, j) in enumerate(_PAIRS):
        cov[:, i, j] = cov[:, j, i] = data[:, 35 + c]
    out["cov"] = cov
    return out
