"""The LMI problems as parametrized cvxpy problems (DPP), built once per structure.

Problem data live in scaled coordinates (:class:`Scaled`); :func:`build` makes the LMI set
of one design with the data as cvxpy Parameters, :func:`get_problem` caches it per
structure (a re-solve for another airframe, weight values or gamma skips cvxpy's
canonicalization), :func:`set_params` fills the values and :func:`solve` runs the solver.
See docs/synthesis.md for the formulation.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import warnings
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadpayload.bridge.control.design import DesignConfig
from quadpayload.bridge.control.tracking import ExtendedModel, weighted_output
from quadpayload.sim.plant.state import N_INPUTS, N_TRACKING, TRACKING_STATE_NAMES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Scaled:
    """Problem data in scaled coordinates: ebar = S_x ebar_s, du = s_u du_s.

    The noise w and the outputs z are not scaled, so every norm and gamma is the same in
    both coordinates, and so is the ellipsoid level (X = S_x X_s S_x).
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    Q2: np.ndarray  # C2x' C2x (state part of the H2 output)
    W2u: np.ndarray  # D2u' D2u (input part, diagonal)
    Ci: np.ndarray
    Di: np.ndarray
    sx: np.ndarray
    su: float
    umax: float  # scaled input bound
    zc_index: tuple[int, ...]  # constrained states
    zmax: np.ndarray  # their bounds, scaled
    e0: np.ndarray  # scaled initial error (may be empty)


def scaled(model: ExtendedModel, cfg: DesignConfig, *, scale: bool) -> Scaled:
    sx = cfg.scaling.state_vector() if scale else np.ones(N_TRACKING)
    su = cfg.scaling.input_rad_s if scale else 1.0
    inv = 1.0 / sx
    z2, zi = weighted_output(cfg.h2), weighted_output(cfg.hinf)
    c = cfg.constraints
    e0 = np.asarray(c.initial_error, dtype=float)
    zc_index = tuple(TRACKING_STATE_NAMES.index(n) for n in c.outputs)
    C2 = z2.C * sx[None, :]
    D2 = z2.D * su
    return Scaled(
        A=inv[:, None] * model.Abar * sx[None, :],
        B1=inv[:, None] * model.Bw,
        B2=-inv[:, None] * model.Bu * su,
        Q2=C2.T @ C2,
        W2u=D2.T @ D2,
        Ci=zi.C * sx[None, :],
        Di=zi.D * su,
        sx=sx,
        su=su,
        umax=c.input_max_rad_s / su,
        zc_index=zc_index,
        zmax=np.array([c.outputs[n] for n in c.outputs]) / sx[list(zc_index)]
        if zc_index
        else np.zeros(0),
        e0=e0 * inv if e0.size else e0,
    )


# --------------------------------------------------------------------------------------
# Parametrized cvxpy problems (DPP), cached per structure


@dataclass
class Built:
    problem: Any
    params: dict[str, Any]
    vars: dict[str, Any]


CACHE: OrderedDict[tuple, Built] = OrderedDict()
CACHE_SIZE = 16
#: A cached problem holds its parameter values and solution: one synthesis at a time.
LOCK = threading.RLock()


def problem_key(
    design: str, s: Scaled, cfg: DesignConfig, constrained: bool, min_gamma: bool
) -> tuple:
    return (
        design,
        getattr(cfg.decay_rate_1_s, design) > 0,
        s.Ci.shape[0],
        s.zc_index if constrained else (),
        constrained and s.e0.size > 0,
        constrained,
        min_gamma,
        cfg.margin,
    )


def build(
    design: str,
    with_decay: bool,
    n_zi: int,
    zc_index: tuple[int, ...],
    with_e0: bool,
    constrained: bool,
    min_gamma: bool,
    margin: float,
) -> Built:
    """The LMI problem of one design, with the data as cvxpy Parameters (DPP).

    Only the blocks that are needed are built (see docs/synthesis.md, "Structure"):

    - H-infinity in the normalization ``[[He(A X + B2 R) + B1 B1', (Ci X + Di R)'],
      [Ci X + Di R, -mu I]] < 0`` with ``mu = gamma^2`` (Lemma 2 with Q = X / gamma); it
      implies the H2 Lyapunov inequality, which the mixed design therefore does not repeat.
    - H2 cost ``trace(C2x X C2x') + trace(D2u' D2u U)`` with ``[[U, R], [R', X]] >= 0``: the
      state rows of z2 are linear in X, so only the inputs need a Schur complement, and the
      same U carries the input constraints ``U_ii <= u_max^2 / alpha``; with a step, the
      same cone also carries its level (``[[U, c, R], [c', alpha, e0'], [R', e0, X]]``).
    - Output constraints on states are linear: ``X_jj <= zc_max^2 / alpha``.
    """
    import cvxpy as cp

    n, m = N_TRACKING, N_INPUTS
    P: dict[str, Any] = {
        "A": cp.Parameter((n, n), name="A"),
        "B2": cp.Parameter((n, m), name="B2"),
        "B1B1": cp.Parameter((n, n), name="B1B1", PSD=True),
    }
    X = cp.Variable((n, n), symmetric=True, name="X")
    R = cp.Variable((m, n), name="R")
    V: dict[str, Any] = {"X": X, "R": R}
    cons = []
    eye = np.eye
    AXR = P["A"] @ X + X @ P["A"].T + P["B2"] @ R + R.T @ P["B2"].T + P["B1B1"]
    objective = cp.Minimize(0)
    need_u = design in ("h2", "mixed") or constrained
    if need_u:
        U = cp.Variable((m, m), symmetric=True, name="U")
        V["U"] = U
        if constrained and with_e0:
            # One cone for both Schur complements: with c free, [[U, c, R], [c', alpha, e0'],
            # [R', e0, X]] >= 0 holds iff U >= R X^-1 R' and alpha >= e0' X^-1 e0 (take
            # c = R X^-1 e0), so the separate 20 x 20 cone of the ellipsoid is not needed.
            P["alpha"] = cp.Parameter((1, 1), name="alpha", nonneg=True)
            P["e0"] = cp.Parameter((n, 1), name="e0")
            c = cp.Variable((m, 1), name="c")
            cons.append(
                cp.bmat([[U, c, R], [c.T, P["alpha"], P["e0"].T], [R.T, P["e0"], X]])
                >> margin * eye(n + m + 1)
            )
        else:
            cons.append(cp.bmat([[U, R], [R.T, X]]) >> margin * eye(n + m))
    else:
        cons.append(X >> margin * eye(n))
    if design in ("h2", "mixed"):
        P["Q2"] = cp.Parameter((n, n), name="Q2", PSD=True)
        P["W2u"] = cp.Parameter((m, m), name="W2u", PSD=True)
        objective = cp.Minimize(cp.sum(cp.multiply(P["Q2"], X)) + cp.sum(cp.multiply(P["W2u"], U)))
    if design == "h2":
        cons.append(AXR << -margin * eye(n))
    if with_decay:
        # Decay rate d (an LMI region): He((A + d I) X + B2 R) < 0 puts the poles left of -d.
        P["Ad"] = cp.Parameter((n, n), name="Ad")
        AdXR = P["Ad"] @ X + X @ P["Ad"].T + P["B2"] @ R + R.T @ P["B2"].T
        cons.append(AdXR << -margin * eye(n))
    if design in ("hinf", "mixed"):
        P["Ci"] = cp.Parameter((n_zi, n), name="Ci")
        P["Di"] = cp.Parameter((n_zi, m), name="Di")
        if min_gamma:
            mu = cp.Variable(name="mu", nonneg=True)
            V["mu"] = mu
            objective = cp.Minimize(mu)
        else:
            mu = cp.Parameter(name="mu", nonneg=True)
            P["mu"] = mu
        CXR = P["Ci"] @ X + P["Di"] @ R
        cons.append(cp.bmat([[AXR, CXR.T], [CXR, -mu * eye(n_zi)]]) << -margin * eye(n + n_zi))
    if constrained:
        P["umax2"] = cp.Parameter(m, name="umax2", nonneg=True)  # u_max^2 / alpha
        cons.append(cp.diag(U) <= P["umax2"])
        if zc_index:
            P["zmax2"] = cp.Parameter(len(zc_index), name="zmax2", nonneg=True)
            cons.append(cp.hstack([X[i, i] for i in zc_index]) <= P["zmax2"])
    problem = cp.Problem(objective, cons)
    if not problem.is_dpp():  # pragma: no cover - guards edits of the formulation
        raise RuntimeError("synthesis problem is not DPP")
    return Built(problem, P, V)


def get_problem(key: tuple, reuse: bool, builder: Callable[..., Built] | None = None) -> Built:
    """The problem of ``key`` (built by ``builder(*key[1:])``, default :func:`build(*key)`),
    from the cache when ``reuse`` and it is there; cached for next time when ``reuse``."""
    if reuse and key in CACHE:
        CACHE.move_to_end(key)
        return CACHE[key]
    built = build(*key) if builder is None else builder(*key[1:])
    if reuse:
        CACHE[key] = built
        while len(CACHE) > CACHE_SIZE:
            CACHE.popitem(last=False)
    return built


def set_params(
    built: Built, s: Scaled, cfg: DesignConfig, gamma: float | None, decay: float = 0.0
) -> None:
    alpha = cfg.constraints.alpha
    values = {
        "A": lambda: s.A,
        "Ad": lambda: s.A + decay * np.eye(N_TRACKING),
        "B2": lambda: s.B2,
        "B1B1": lambda: sym(s.B1 @ s.B1.T),
        "Q2": lambda: sym(s.Q2),
        "W2u": lambda: sym(s.W2u),
        "Ci": lambda: s.Ci,
        "Di": lambda: s.Di,
        "umax2": lambda: np.full(N_INPUTS, s.umax**2 / alpha),
        "zmax2": lambda: s.zmax**2 / alpha,
        "alpha": lambda: np.array([[alpha]]),
        "e0": lambda: s.e0.reshape(-1, 1),
        "mu": lambda: gamma**2,
    }
    for name, param in built.params.items():
        param.value = values[name]()


def sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


#: Clarabel settings (benchmarks/synthesis.py, levers "qdldl" and "refine"): the supernodal
#: faer LDL on one thread is 5-25 % cheaper in CPU time than the default qdldl here, and one
#: thread does not compete with the flight loop on the companion. Iterative refinement of the
#: KKT solves costs ~30 % of the solve for bounds that agree to 1e-7 (the certificates,
#: independent of the solver's accuracy, decide anyway). Tolerances stay at the defaults.
CLARABEL_OPTS: dict[str, Any] = {
    "direct_solve_method": "faer",
    "max_threads": 1,
    "iterative_refinement_enable": False,
}


def solve(built: Built, solver_name: str) -> tuple[str, float, float]:
    import cvxpy as cp

    opts: dict[str, Any] = dict(CLARABEL_OPTS) if solver_name == "CLARABEL" else {}
    if solver_name == "SCS":
        # A first-order method: tight tolerances cost minutes here, and its answer is
        # certified (or refused) afterwards anyway.
        opts = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 50_000, "time_limit_secs": 10.0}
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # "Solution may be inaccurate": the status says so, and the certificate decides.
            warnings.simplefilter("ignore", UserWarning)
            built.problem.solve(solver=solver_name, warm_start=True, **opts)
    except cp.error.SolverError as exc:
        return f"solver_error: {exc}", built.problem.compilation_time or 0.0, 0.0
    except Exception as exc:  # clarabel raises a plain Exception for settings it lacks
        if solver_name != "CLARABEL" or not CLARABEL_OPTS or "Bad settings" not in str(exc):
            raise
        # An older clarabel without the faer solver or the thread setting: its defaults.
        log.warning("clarabel settings %s refused (%s); using its defaults", opts, exc)
        CLARABEL_OPTS.clear()
        return solve(built, solver_name)
    wall = time.perf_counter() - t0
    stats = built.problem.solver_stats
    t_solve = float(stats.solve_time) if stats and stats.solve_time is not None else math.nan
    t_canon = float(built.problem.compilation_time or 0.0)
    # cvxpy reports the compile time of the last compilation only; on a cached re-solve it
    # recompiles nothing but the parameter values, which we attribute by difference.
    if not math.isfinite(t_solve):
        t_solve = wall - t_canon
    t_canon = max(wall - t_solve, 0.0)
    return str(built.problem.status), t_canon, t_solve
