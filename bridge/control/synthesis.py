"""State-feedback synthesis for the extended tracking model: H2, H-infinity, mixed, LQR.

The LMIs are the standard state-feedback forms (PAPER_NOTES.md gives the printed typos):

- **H2** (Lemma 1, Scherer-Gahinet-Chilali 1997): minimize trace Z subject to
  ``A X + X A' + B2 R + R' B2' + B1 B1' < 0`` and ``[[Z, C2 X + D2 R], [*, X]] > 0``.
- **H-infinity** (Lemma 2, bounded real):
  ``[[A X + X A' + B2 R + R' B2', *, *], [C X + D R, -g I, *], [B1', 0, -g I]] < 0``, with
  ``g`` given or minimized.
- **Constraints** (Lemmas 2-3) over the invariant ellipsoid {e : e' X^-1 e <= alpha}:
  ``[[U, R], [R', X]] >= 0``, ``U_ii <= u_max^2 / alpha`` (and likewise for the constraint
  outputs), plus ``alpha >= e0' X^-1 e0`` so the ellipsoid holds the step's e0 (in the
  same cone as the inputs: ``[[U, c, R], [c', alpha, e0'], [R', e0, X]] >= 0``, c free).
- **Mixed** (Lemma 3): the H2 objective with the H-infinity and constraint LMIs, one X, R.
- **LQR** (Alothman et al. 2015): the Riccati solution for the ``lqr`` weights.

Here ``x' = A x + B1 w + B2 du`` is eq. (10) with ``B2 = -Bu``, ``B1 = Bw``; the gain
``K = R X^-1`` is then exactly the external ``du = K ebar`` (closed loop ``Abar - Bu K``).

Every LMI is solved in scaled coordinates (``ebar = S_x ebar_s``, ``du = s_u du_s``,
``w = s_u w_s``; see :class:`quadpayload.bridge.control.design.Scaling`) and every result is
certified with :mod:`quadpayload.bridge.control.certificates` before it is returned: a result
that fails its certificate raises :class:`CertificateFailedError` instead of being handed to the
flight code.

Problems are built once per structure with cvxpy Parameters (DPP), so a re-solve for
another airframe, weight values or gamma skips cvxpy's canonicalization. Where the plant and
the weights decouple into input-disjoint blocks, the LMIs are solved per block (see
:func:`decoupled_split`; ``decouple=False`` for the full problem).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadpayload.bridge.control import certificates as cert
from quadpayload.bridge.control.decoupling import Split, decoupled_split, split_for, split_problem
from quadpayload.bridge.control.design import DesignConfig
from quadpayload.bridge.control.errors import (
    CertificateFailedError,
    GainsFileError,
    InfeasibleDesignError,
    SynthesisError,
)
from quadpayload.bridge.control.gains_file import DESIGNS, DesignResult
from quadpayload.bridge.control.infeasibility import explain_infeasible
from quadpayload.bridge.control.lmi_problem import (
    LOCK,
    Scaled,
    get_problem,
    problem_key,
    scaled,
    set_params,
    solve,
)
from quadpayload.bridge.control.tracking import (
    ExtendedModel,
    Output,
    constraint_output,
    extended_model,
    weighted_output,
)
from quadpayload.firmware_params import Airframe
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant.state import N_INPUTS

__all__ = [
    "DESIGNS",
    "SOLVERS",
    "CertificateFailedError",
    "DesignResult",
    "GainsFileError",
    "InfeasibleDesignError",
    "SynthesisError",
    "check_result",
    "synthesize",
]

log = logging.getLogger(__name__)

SOLVERS: tuple[str, ...] = ("CLARABEL", "SCS")
#: Relative slack allowed between an LMI bound and the independently computed value.
CERT_RTOL = 1e-6
#: Scaled Lyapunov matrices worse conditioned than this are refused (see docs/synthesis.md).
MAX_COND_X = 1e9


# --------------------------------------------------------------------------------------
# Checks of the specification before solving


def _unobservable_modes(A: np.ndarray, C: np.ndarray, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues of A with Re >= 0 that C does not see (PBH test)."""
    bad = []
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real < -1e-9:
            continue
        M = np.vstack([A - lam * np.eye(n), C])
        s = np.linalg.svd(M, compute_uv=False)
        if s[-1] <= tol * max(1.0, s[0]):
            bad.append(complex(lam))
    return bad


def _check_weights(name: str, model: ExtendedModel, out: Output) -> None:
    if np.linalg.matrix_rank(out.D.T @ out.D) < N_INPUTS:
        raise SynthesisError(
            f"[{name}] input = 0: every rotor-speed correction needs a positive weight, or the "
            f"{name} optimum has unbounded gains; set [{name}] input > 0"
        )
    modes = _unobservable_modes(model.Abar, out.C)
    if modes:
        # A mode the weights do not see is not stabilized by the optimum: the problem has no
        # stabilizing minimizer and the LMI solution degenerates (X singular).
        raise SynthesisError(
            f"[{name}] weights leave {len(modes)} marginally stable mode(s) unobserved "
            f"(eigenvalues {', '.join(f'{m.real:.3g}{m.imag:+.3g}j' for m in modes[:4])}): "
            f"no stabilizing {name} optimum exists; give a positive weight to the integral "
            "(or position), swing, tilt and yaw groups"
        )


# --------------------------------------------------------------------------------------
# Synthesis


def synthesize(
    design: str,
    airframe: Airframe,
    config: DesignConfig | None = None,
    *,
    gamma: float | None = None,
    min_gamma: bool = False,
    solver: str = "CLARABEL",
    scale: bool = True,
    reuse: bool = True,
    structure: bool = False,
    model: ExtendedModel | None = None,
    decouple: bool = True,
) -> DesignResult:
    """Design a state-feedback gain for the extended tracking model.

    Parameters
    ----------
    design
        "h2" (Lemma 1), "hinf" (Lemma 2), "mixed" (Lemma 3) or "lqr" (baseline).
    airframe
        The airframe (linearized at hover).
    config
        Weights, constraints and scaling; None: :class:`DesignConfig` defaults.
    gamma
        H-infinity bound for "hinf" / "mixed" (default: ``config.hinf_gamma`` /
        ``config.mixed_gamma``; for "hinf" a None there means minimize).
    min_gamma
        For "hinf": minimize gamma (ignores ``gamma``).
    solver
        "CLARABEL" (default) or "SCS".
    scale
        Solve in scaled coordinates (default; False only to measure the lever).
    reuse
        Reuse the cached parametrized problem of the same structure (skips cvxpy's
        canonicalization; default).
    structure
        Split the LMIs into the even/odd blocks of the airframe's 180-degree symmetry when
        the data have it: 2-5 times faster, exact for symmetric specifications, but with an
        initial error the ellipsoid must then also hold the step turned by 180 degrees,
        which makes the constrained designs more conservative (default False; see
        docs/synthesis.md).
    model
        Extended model to use instead of linearizing ``airframe`` (e.g. for tests).
    decouple
        Solve the LMIs per decoupled block of the plant and weights when they have such
        blocks (default; see :func:`decoupled_split` and docs/synthesis.md): exact without
        constraints, within 3e-5 of the full problem's bound with the default ones, and
        falls back to the full problem when the blocks are infeasible. False: always the
        full 19-state problem. Ignored when ``structure`` is True.

    Returns
    -------
    DesignResult
        Certified: closed loop Hurwitz, achieved norms within the LMI bounds, constraint
        bounds within their limits.

    Raises
    ------
    SynthesisError
        Unknown design or solver, a weight choice with no stabilizing optimum, a bad gamma.
    InfeasibleDesignError
        The LMI set is infeasible (names the set and what to relax).
    CertificateFailedError
        The solution fails an independent check (e.g. an ill-conditioned SCS solution).
    """
    if design not in DESIGNS:
        raise SynthesisError(f"unknown design {design!r}; choose one of {', '.join(DESIGNS)}")
    solver_name = str(solver).upper()
    if solver_name not in SOLVERS:
        raise SynthesisError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    cfg = config if config is not None else DesignConfig()
    if not isinstance(cfg, DesignConfig):
        raise SynthesisError(
            "config must be a DesignConfig (see quadpayload.bridge.control.design)"
        )
    if gamma is not None:
        check_positive("gamma", gamma, SynthesisError)
    model = model if model is not None else extended_model(airframe)

    if design == "lqr":
        return _lqr(model, airframe, cfg)

    if design in ("h2", "mixed"):
        _check_weights("h2", model, weighted_output(cfg.h2))
    use_min = False
    g_used: float | None = None
    if design == "hinf":
        use_min = bool(min_gamma) or (gamma is None and cfg.hinf_gamma is None)
        g_used = None if use_min else float(gamma if gamma is not None else cfg.hinf_gamma)
    elif design == "mixed":
        if min_gamma:
            raise SynthesisError("--min-gamma applies to the hinf design; mixed needs a gamma")
        g_used = float(gamma if gamma is not None else cfg.mixed_gamma)

    constrained = design in cfg.constraints.apply_to
    if (
        design == "hinf"
        and not constrained
        and np.linalg.matrix_rank(weighted_output(cfg.hinf).D) < N_INPUTS
    ):
        raise SynthesisError(
            "[hinf] input = 0 without constraints: the noise enters with the inputs, so the "
            "H-infinity bound can be pushed to 0 by ever larger gains; set [hinf] input > 0 "
            "or apply the constraints to hinf"
        )
    s = scaled(model, cfg, scale=scale)
    decay = getattr(cfg.decay_rate_1_s, design)
    if structure:
        split = split_for(s)
    else:
        split = decoupled_split(s, constrained) if decouple else None
    problem = SynthesisProblem(
        design=design,
        airframe=airframe,
        cfg=cfg,
        model=model,
        s=s,
        split=split,
        constrained=constrained,
        min_gamma=use_min,
        gamma=g_used,
        decay_1_s=decay,
        solver=solver_name,
        scaled=scale,
        reuse=reuse,
    )
    with LOCK:
        return _solve_problem(problem)


@dataclass(frozen=True)
class SynthesisProblem:
    """One LMI synthesis, fully specified: what :func:`synthesize` hands its solver step.

    Attributes
    ----------
    design, airframe, cfg, model
        As passed to :func:`synthesize` (``cfg`` resolved, ``model`` linearized).
    s
        The problem data in scaled coordinates.
    split
        The decoupled or even/odd block structure, or None for the full problem.
    constrained
        Whether the constraint LMIs apply to this design.
    min_gamma
        Minimize the H-infinity bound (``hinf`` only) instead of fixing ``gamma``.
    gamma
        The fixed H-infinity bound, or None.
    decay_1_s
        Decay-rate region (poles left of ``-decay_1_s``; 0: none), 1/s.
    solver
        "CLARABEL" or "SCS".
    scaled
        Whether ``s`` is in scaled coordinates (reported in the result's solver info).
    reuse
        Reuse cached parametrized problems.
    """

    design: str
    airframe: Airframe
    cfg: DesignConfig
    model: ExtendedModel
    s: Scaled
    split: Split | None
    constrained: bool
    min_gamma: bool
    gamma: float | None
    decay_1_s: float
    solver: str
    scaled: bool
    reuse: bool


def _solve_problem(p: SynthesisProblem) -> DesignResult:
    design, airframe, cfg, model, s, split = p.design, p.airframe, p.cfg, p.model, p.s, p.split
    constrained, use_min, g_used, decay = p.constrained, p.min_gamma, p.gamma, p.decay_1_s
    solver_name, scale, reuse = p.solver, p.scaled, p.reuse
    t0 = time.perf_counter()
    if split is None:
        built = get_problem(problem_key(design, s, cfg, constrained, use_min), reuse)
        set_params(built, s, cfg, g_used, decay)
    else:
        built = split_problem(design, s, split, cfg, constrained, use_min, g_used, decay, reuse)
    status, t_canon, t_solve = solve(built, solver_name)
    t_total = time.perf_counter() - t0

    if (
        status not in ("optimal", "optimal_inaccurate")
        and split is not None
        and split.kind != ("even/odd split")
    ):
        # The decoupled blocks are a restriction where constraints couple them: before
        # calling the specification infeasible, try the full problem.
        log.info("%s: decoupled blocks %s; solving the full problem", design, status)
        split = None
        built = get_problem(problem_key(design, s, cfg, constrained, use_min), reuse)
        set_params(built, s, cfg, g_used, decay)
        status, t_canon, t_solve = solve(built, solver_name)
        t_total = time.perf_counter() - t0
    if status not in ("optimal", "optimal_inaccurate"):
        if split is not None:
            # The split also asks the ellipsoid to hold the mirrored step; say so if the
            # full problem would have been feasible.
            full = get_problem(problem_key(design, s, cfg, constrained, use_min), True)
            set_params(full, s, cfg, g_used, decay)
            if solve(full, solver_name)[0] in ("optimal", "optimal_inaccurate"):
                raise InfeasibleDesignError(
                    f"{design} LMIs infeasible with the even/odd split (which also needs the "
                    "step turned by 180 degrees inside the ellipsoid) but feasible without: "
                    "use structure=False, or relax gamma or the constraints"
                )
        explain_infeasible(design, cfg, s, g_used, constrained, solver_name, status)
    Xs = np.asarray(built.vars["X"].value)
    if split is None:
        Rs = np.asarray(built.vars["R"].value)
    else:
        Rs = np.vstack(split.S).T @ np.asarray(built.vars["Rrot"].value)
    if not (np.all(np.isfinite(Xs)) and np.all(np.isfinite(Rs))):
        raise CertificateFailedError(f"{solver_name} returned a non-finite solution ({status})")
    Xs = 0.5 * (Xs + Xs.T)
    cond_x = float(np.linalg.cond(Xs))
    Ks = np.linalg.solve(Xs.T, Rs.T).T  # R X^-1
    K = s.su * Ks / s.sx[None, :]
    X = s.sx[:, None] * Xs * s.sx[None, :]

    bounds: dict[str, float | None] = {"h2": None, "hinf": None}
    if design in ("h2", "mixed"):
        bounds["h2"] = float(np.sqrt(max(built.problem.objective.value, 0.0)))
    if design in ("hinf", "mixed"):
        mu = float(built.vars["mu"].value) if use_min else float(g_used) ** 2
        bounds["hinf"] = math.sqrt(max(mu, 0.0))
        g_used = bounds["hinf"]
    solver_info = {
        "name": solver_name,
        "status": status,
        "canonicalize_s": t_canon,
        "solve_s": t_solve,
        "total_s": t_total,
        "cond_X": cond_x,
        "scaled": scale,
        "structure": split.kind if split is not None else "full",
    }
    result = _certify(design, model, airframe, cfg, K, X, bounds, solver_info, g_used, constrained)
    if cond_x > MAX_COND_X:
        raise CertificateFailedError(
            f"{solver_name}: the Lyapunov matrix X has condition number {cond_x:.2g} "
            f"(> {MAX_COND_X:.0e}); its gain is not trustworthy. Use solver CLARABEL or relax "
            "the specification"
        )
    log.info("%s design: bounds %s achieved %s (%.3f s)", design, bounds, result.achieved, t_total)
    return result


def _certify(
    design: str,
    model: ExtendedModel,
    airframe: Airframe,
    cfg: DesignConfig,
    K: np.ndarray,
    X: np.ndarray,
    bounds: dict[str, float | None],
    solver_info: dict[str, Any],
    gamma: float | None,
    constrained: bool,
) -> DesignResult:
    """Compute everything independently of the LMI and refuse what does not hold."""
    name = solver_info["name"]
    if not np.all(np.isfinite(K)):
        raise CertificateFailedError(f"{name}: the gain has non-finite entries")
    Acl = model.Abar - model.Bu @ K
    poles = np.linalg.eigvals(Acl)
    if not np.all(poles.real < 0):
        raise CertificateFailedError(
            f"{name} ({solver_info['status']}): the closed loop is not Hurwitz (largest real "
            f"part {poles.real.max():.3g}); cond(X) = {solver_info['cond_X']:.2g}. Use solver "
            "CLARABEL or relax the specification"
        )
    z2, zi = weighted_output(cfg.h2), weighted_output(cfg.hinf)
    achieved = {
        "h2": cert.h2_norm(Acl, model.Bw, z2.C + z2.D @ K),
        "hinf": cert.hinf_norm(Acl, model.Bw, zi.C + zi.D @ K),
    }
    for norm, bound in bounds.items():
        if bound is not None and achieved[norm] > bound * (1 + CERT_RTOL):
            raise CertificateFailedError(
                f"{name} ({solver_info['status']}): achieved {norm} norm {achieved[norm]:.6g} "
                f"exceeds the LMI bound {bound:.6g}; cond(X) = {solver_info['cond_X']:.2g}. "
                "Use solver CLARABEL or increase margin"
            )
    c = cfg.constraints
    e0 = np.asarray(c.initial_error, dtype=float)
    level = cert.ellipsoid_level(e0, X) if e0.size else math.nan
    alpha = c.alpha if (constrained or not e0.size) else max(level, 1e-300)
    decrease = cert.lyapunov_decrease(Acl, X)
    zc = constraint_output(c)
    u_sup = [float(cert.ellipsoid_support(K[i], X, alpha)) for i in range(N_INPUTS)]
    z_sup = {n: float(cert.ellipsoid_support(zc.C[j], X, alpha)) for j, n in enumerate(zc.names)}
    if constrained:
        problems = []
        if decrease >= 0:
            problems.append(f"the ellipsoid is not invariant (max eig {decrease:.3g})")
        if e0.size and level > alpha * (1 + CERT_RTOL):
            problems.append(f"e0 lies outside the ellipsoid (level {level:.6g} > {alpha:g})")
        for i, v in enumerate(u_sup):
            if v > c.input_max_rad_s * (1 + CERT_RTOL):
                problems.append(f"|du_{i + 1}| reaches {v:.6g} > {c.input_max_rad_s:g} rad/s")
        for n, v in z_sup.items():
            if v > c.outputs[n] * (1 + CERT_RTOL):
                problems.append(f"|{n}| reaches {v:.6g} > {c.outputs[n]:g}")
        if problems:
            raise CertificateFailedError(
                f"{name} ({solver_info['status']}): constraint certificate fails: "
                + "; ".join(problems)
                + ". Use solver CLARABEL or increase margin"
            )
    constraint_bounds = {
        "enforced": constrained,
        "alpha": float(alpha),
        "initial_level": float(level) if e0.size else None,
        "lyapunov_max_eig": decrease,
        "inputs_rad_s": u_sup,
        "outputs": z_sup,
        "input_max_rad_s": c.input_max_rad_s,
        "output_max": dict(c.outputs),
    }
    return DesignResult(
        design=design,
        K=K,
        bounds=bounds,
        achieved=achieved,
        poles=poles,
        airframe_hash=airframe.params_hash(),
        X=X,
        constraint_bounds=constraint_bounds,
        solver=solver_info,
        gamma=gamma,
        config=cfg.to_dict(),
    )


def _lqr(model: ExtendedModel, airframe: Airframe, cfg: DesignConfig) -> DesignResult:
    import scipy.linalg as sla

    out = weighted_output(cfg.lqr)
    _check_weights("lqr", model, out)
    t0 = time.perf_counter()
    Q = out.C.T @ out.C
    Rm = out.D.T @ out.D
    B2 = -model.Bu
    try:
        P = sla.solve_continuous_are(model.Abar, B2, Q, Rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SynthesisError(
            f"[lqr] the Riccati equation has no stabilizing solution: {exc}"
        ) from None
    K = -np.linalg.solve(Rm, B2.T @ P)
    t = time.perf_counter() - t0
    P = 0.5 * (P + P.T)
    X = np.linalg.inv(P)
    info = {
        "name": "scipy.linalg.solve_continuous_are",
        "status": "optimal",
        "canonicalize_s": 0.0,
        "solve_s": t,
        "total_s": t,
        "cond_X": float(np.linalg.cond(X)),
        "scaled": False,
    }
    return _certify(
        "lqr", model, airframe, cfg, K, X, {"h2": None, "hinf": None}, info, None, False
    )


def check_result(result: DesignResult, airframe: Airframe) -> DesignResult:
    """Re-check a result (e.g. one loaded from a gains file) against an airframe.

    Recomputes the closed loop, the achieved norms and the constraint bounds from K and X
    alone and compares them with the stored LMI bounds.

    Raises
    ------
    SynthesisError
        If the result was made for another airframe (hash mismatch).
    CertificateFailedError
        If the gain does not stabilize, exceeds a stored bound, or breaks a constraint.
    """
    if result.airframe_hash != airframe.params_hash():
        raise SynthesisError(
            "the gains were made for another airframe (airframe_hash differs); run "
            "`quadpayload synth` for this .params file"
        )
    cfg = result.design_config()
    info = dict(result.solver) or {"name": "stored", "status": "unknown"}
    info.setdefault("name", "stored")
    info.setdefault("status", "unknown")
    info.setdefault("cond_X", float(np.linalg.cond(result.X)))
    constrained = result.design in cfg.constraints.apply_to and result.design != "lqr"
    return _certify(
        result.design,
        extended_model(airframe),
        airframe,
        cfg,
        result.K,
        result.X,
        result.bounds,
        info,
        result.gamma,
        constrained,
    )
