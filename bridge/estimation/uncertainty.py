"""Standard deviations read from the estimator's covariance: bounds and convergence."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np


def max_std(P: np.ndarray, indices: Iterable[int]) -> float:
    """The largest standard deviation among ``indices`` (negative variances as 0; NaN if
    any is NaN, so that bounds checked with ``not std <= bound`` fail on it).

    The variances are read one by one: this runs every control step, before the command
    leaves, and numpy's whole-diagonal operations cost more than the arithmetic.
    """
    worst = 0.0
    for i in indices:
        v = float(P[i, i])
        if math.isnan(v):
            return math.nan
        worst = max(worst, v)
    return math.sqrt(worst)


def std_given(P: np.ndarray, given: Iterable[int], n: int) -> np.ndarray:
    """Standard deviations of the first ``n`` states were the states ``given`` known (the
    covariance conditioned on them; those with zero variance are known already).

    The estimator conditions on the cable length and payload mass: in hover the length is
    not observable (nothing swings), so the payload's height is as uncertain as the length
    until the flight's first motion swings the cable. Convergence is judged on what the
    readings can settle; the length's share is reported apart.
    """
    par = [i for i in given if P[i, i] > 0.0]
    if not par:
        return np.sqrt(np.clip(np.diag(P)[:n], 0.0, None))
    Pxp = P[:n, par]
    cond = np.diag(P)[:n] - np.einsum("ij,ji->i", Pxp, np.linalg.solve(P[np.ix_(par, par)], Pxp.T))
    return np.sqrt(np.clip(cond, 0.0, None))
