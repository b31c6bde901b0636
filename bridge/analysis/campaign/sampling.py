"""The sample plan: which parameter values and which seed each run gets.

Points of the unit cube come from a seeded generator (``random``), a Latin hypercube
(``lhs``) or a scrambled Sobol sequence (``sobol``), both from :mod:`scipy.stats.qmc`, and
are scaled into the box. Each run's own seed comes from :class:`numpy.random.SeedSequence`
spawned by the run id, so it does not depend on how many runs the campaign has.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.stats import qmc

from quadpayload.bridge.analysis.campaign.space import Box, CampaignError

SAMPLERS: tuple[str, ...] = ("random", "lhs", "sobol")


def run_seed(campaign_seed: int, run_id: int) -> int:
    """The seed of run ``run_id`` (a 32-bit integer), independent of the campaign size."""
    ss = np.random.SeedSequence(int(campaign_seed), spawn_key=(int(run_id),))
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def _qmc_engine(cls: type, d: int, gen: np.random.Generator):
    try:
        return cls(d, rng=gen)
    except TypeError:  # scipy < 1.15 names it seed
        return cls(d, seed=gen)


def unit_points(n: int, d: int, seed: int, sampler: str) -> np.ndarray:
    """n points of [0, 1)^d from the sampler, reproducible from ``seed``."""
    if sampler not in SAMPLERS:
        raise CampaignError(f"unknown sampler {sampler!r}; choose one of {', '.join(SAMPLERS)}")
    if n < 1:
        raise CampaignError(f"--runs must be at least 1, got {n}")
    gen = np.random.default_rng(int(seed))
    if d == 0:
        return np.zeros((n, 0))
    if sampler == "random":
        return gen.random((n, d))
    if sampler == "lhs":
        return _qmc_engine(qmc.LatinHypercube, d, gen).random(n)
    with warnings.catch_warnings():
        # Sobol's balance properties need n = 2^k; any n is still a valid low-discrepancy set.
        warnings.simplefilter("ignore", UserWarning)
        return _qmc_engine(qmc.Sobol, d, gen).random(n)


def plan(box: Box, n: int, seed: int, sampler: str) -> list[tuple[int, int, dict[str, float]]]:
    """[(run_id, run seed, {name: value}), ...] for runs 0 .. n-1."""
    varied = [i for i, (_, lo, hi) in enumerate(box.ranges) if hi > lo]
    u = unit_points(n, len(varied), seed, sampler)
    rows = []
    for run_id in range(n):
        full = np.zeros(len(box.ranges))
        full[varied] = u[run_id]
        rows.append((run_id, run_seed(seed, run_id), box.scale(list(full))))
    return rows
