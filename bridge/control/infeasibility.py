"""Why a design is infeasible: the LMI subsets re-solved until the failing one is found.

:func:`explain_infeasible` runs after a solver reports a design infeasible; it raises an
:class:`~quadpayload.bridge.control.errors.InfeasibleDesignError` whose message names the
failing LMI set (Lemmas 1-3 of the paper) and what to relax, e.g. the smallest gamma the
H-infinity LMI admits.
"""

from __future__ import annotations

import math

import numpy as np

from quadpayload.bridge.control.design import DesignConfig
from quadpayload.bridge.control.errors import InfeasibleDesignError
from quadpayload.bridge.control.lmi_problem import (
    Scaled,
    get_problem,
    problem_key,
    set_params,
    solve,
)
from quadpayload.sim.plant.state import N_INPUTS


def explain_infeasible(
    design: str,
    cfg: DesignConfig,
    s: Scaled,
    gamma: float | None,
    constrained: bool,
    solver_name: str,
    status: str,
) -> None:
    """Find which LMI set fails by re-solving subsets, and raise a message that says so."""
    c = cfg.constraints
    limits = f"|du_i| <= {c.input_max_rad_s:g} rad/s" + "".join(
        f", |{k}| <= {v:g}" for k, v in c.outputs.items()
    )
    relax_c = (
        "relax constraints.input_max_rad_s or constraints.outputs, or shrink "
        "constraints.initial_error"
    )
    if design == "h2":
        if constrained and _feasible("h2", s, cfg, None, False, solver_name):
            raise InfeasibleDesignError(
                f"H2 LMI set (Lemma 1) with the constraint LMIs ({limits}) infeasible: {relax_c}"
            )
        raise InfeasibleDesignError(
            f"H2 LMI set (Lemma 1) not solved by {solver_name} ({status}); check the [h2] "
            "weights, or try the other solver"
        )
    lemma = 2 if design == "hinf" else 3
    if constrained and not _feasible("hinf", s, cfg, None, True, solver_name):
        raise InfeasibleDesignError(
            f"constraint LMIs (Lemma {lemma}) infeasible: no gain keeps {limits} over an "
            f"invariant ellipsoid that contains the initial error; {relax_c}"
        )
    if gamma is not None:
        g_free = min_gamma(s, cfg, False, solver_name)
        if gamma <= g_free:
            raise InfeasibleDesignError(
                f"H-infinity LMI (bounded real, Lemma {lemma}) infeasible at gamma = "
                f"{gamma:.4g}: relax gamma to more than {g_free:.4g}"
            )
        if constrained:
            g_con = min_gamma(s, cfg, True, solver_name)
            raise InfeasibleDesignError(
                f"H-infinity LMI together with the constraint LMIs (Lemma {lemma}) infeasible "
                f"at gamma = {gamma:.4g}: relax gamma to more than {g_con:.4g}, or "
                f"{relax_c}"
            )
    raise InfeasibleDesignError(
        f"{design} LMI set (Lemma {lemma}) not solved by {solver_name} ({status}); try the "
        "other solver"
    )


def _feasible(
    design: str,
    s: Scaled,
    cfg: DesignConfig,
    gamma: float | None,
    constrained: bool,
    solver_name: str,
) -> bool:
    built = get_problem(
        problem_key(design, s, cfg, constrained, design == "hinf" and gamma is None), True
    )
    set_params(built, s, cfg, gamma)
    status, *_ = solve(built, solver_name)
    return status in ("optimal", "optimal_inaccurate")


def min_gamma(s: Scaled, cfg: DesignConfig, constrained: bool, solver_name: str) -> float:
    if not constrained and np.linalg.matrix_rank(s.Di) < N_INPUTS:
        return 0.0  # without constraints or input weight the infimum is 0 (large gains)
    built = get_problem(problem_key("hinf", s, cfg, constrained, True), True)
    set_params(built, s, cfg, None)
    status, *_ = solve(built, solver_name)
    if status not in ("optimal", "optimal_inaccurate"):
        return math.inf
    return math.sqrt(max(float(built.vars["mu"].value), 0.0))
