"""Designs on the rotor-lag / delay-augmented model, nominal or robust over a parameter box.

**Augmented designs.** :func:`synthesize_augmented` solves the LMIs of
:mod:`.synthesis` (H2, H-infinity with the constraints, mixed) on the model of
:mod:`.augment`, whose state carries the rotor speeds and the delay; LQR solves the Riccati
equation of the same model.

**Polytopic robust synthesis.** Over a box of payload mass, cable length and rotor time
constant (:class:`RobustBox`), the same LMIs are imposed at every vertex ``(A_i, B1_i,
B2_i)`` with **one** Lyapunov matrix X and one ``R = K X``. Each vertex LMI is affine in
``(A_i, B2_i)`` for fixed (X, R), so it holds on the convex hull of the vertices' matrices:
over the rotor time constant that hull is exact (A and B2 are affine in ``1 / tau``); over
mass and cable length the matrices are not affine in the parameters, so the interior is
checked on a grid (:mod:`.margins`) rather than claimed. Because X is common, the H2 bound
``trace(C2 X C2') + trace(D2 U D2')`` and the H-infinity bound gamma hold at every vertex, and
the constraint ellipsoid ``{x : x' X^-1 x <= alpha}`` is invariant at every vertex, so the
input and attitude bounds hold for every plant in the box.

Every result is certified without the LMI solution: per vertex the design-model closed loop
is Hurwitz and its achieved norms (Gramian, Hamiltonian bisection) lie within the bounds; the
margins of the law as it runs (:mod:`.margins`) are computed on the plant with the true rotor
lag and delay. A result whose certificates miss the configured requirements
(:class:`Requirements`) is refused with one line saying which.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import warnings
from typing import Any

import numpy as np

from quadpayload.bridge.control import certificates as cert
from quadpayload.bridge.control import margins as mg
from quadpayload.bridge.control.augment import Augmentation, AugmentedModel, augment, pad_output
from quadpayload.bridge.control.augmented_gains import (  # noqa: F401 - re-exported
    JSON_FORMAT,
    AugmentedResult,
    load_gains,
)
from quadpayload.bridge.control.design import DesignConfig
from quadpayload.bridge.control.errors import (
    CertificateFailedError,
    InfeasibleDesignError,
    SynthesisError,
)
from quadpayload.bridge.control.lmi_problem import CLARABEL_OPTS
from quadpayload.bridge.control.synthesis import CERT_RTOL, MAX_COND_X
from quadpayload.bridge.control.tracking import extended_model, weighted_output
from quadpayload.bridge.control.uncertainty import Requirements, RobustBox, Vertex
from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.state import N_INPUTS, N_TRACKING, TRACKING_STATE_NAMES

log = logging.getLogger(__name__)

LMI_DESIGNS = ("h2", "hinf", "mixed")


# ------------------------------------------------------------------------------ models


def vertex_model(airframe: Airframe, vertex: Vertex, aug: Augmentation) -> AugmentedModel:
    """The augmented design model of one plant of the box."""
    return augment(
        extended_model(vertex.airframe(airframe)),
        dataclasses.replace(aug, rotor_lag_s=vertex.rotor_lag_s),
    )


def nominal_vertex(aug: Augmentation) -> Vertex:
    return Vertex(1.0, 1.0, aug.rotor_lag_s)


# ------------------------------------------------------------------------------ LMIs


def _scales(cfg: DesignConfig, n: int) -> tuple[np.ndarray, float]:
    sx = np.concatenate(
        [cfg.scaling.state_vector(), np.full(n - N_TRACKING, cfg.scaling.input_rad_s)]
    )
    return sx, cfg.scaling.input_rad_s


def _solve_lmis(
    design: str,
    models: list[AugmentedModel],
    cfg: DesignConfig,
    gamma: float | None,
    constrained: bool,
    decay: float,
) -> dict[str, Any]:
    """The LMIs of :mod:`.synthesis` with one X over all vertex models (scaled)."""
    import cvxpy as cp

    n = models[0].n
    sx, su = _scales(cfg, n)
    inv = 1.0 / sx
    z2, zi = pad_output(weighted_output(cfg.h2), n), pad_output(weighted_output(cfg.hinf), n)
    C2, D2 = z2.C * sx, z2.D * su
    Ci, Di = zi.C * sx, zi.D * su
    margin = cfg.margin
    c = cfg.constraints
    eye = np.eye
    X = cp.Variable((n, n), symmetric=True, name="X")
    R = cp.Variable((N_INPUTS, n), name="R")
    U = cp.Variable((N_INPUTS, N_INPUTS), symmetric=True, name="U")
    cons = []
    e0 = np.zeros(n)
    if c.initial_error:
        e0[:N_TRACKING] = c.initial_error
    e0 = e0 * inv
    if constrained:
        alpha = c.alpha
        if np.any(e0):
            cv = cp.Variable((N_INPUTS, 1))
            cons.append(
                cp.bmat(
                    [[U, cv, R], [cv.T, np.array([[alpha]]), e0[None, :]], [R.T, e0[:, None], X]]
                )
                >> margin * eye(n + N_INPUTS + 1)
            )
        else:
            cons.append(cp.bmat([[U, R], [R.T, X]]) >> margin * eye(n + N_INPUTS))
        cons.append(cp.diag(U) <= (c.input_max_rad_s / su) ** 2 / alpha)
        for name, bound in c.outputs.items():
            j = TRACKING_STATE_NAMES.index(name)
            cons.append(X[j, j] <= (bound * inv[j]) ** 2 / alpha)
    elif design in ("h2", "mixed"):
        cons.append(cp.bmat([[U, R], [R.T, X]]) >> margin * eye(n + N_INPUTS))
    else:
        cons.append(X >> margin * eye(n))
    mu = None
    if design in ("hinf", "mixed"):
        mu = cp.Variable(nonneg=True, name="mu") if gamma is None else gamma**2
    nz = Ci.shape[0]
    for mdl in models:
        A = inv[:, None] * mdl.A * sx[None, :]
        B2 = inv[:, None] * mdl.B2 * su
        B1 = inv[:, None] * mdl.B1
        AXR = A @ X + X @ A.T + B2 @ R + R.T @ B2.T + B1 @ B1.T
        if design == "h2":
            cons.append(AXR << -margin * eye(n))
        else:
            CXR = Ci @ X + Di @ R
            cons.append(cp.bmat([[AXR, CXR.T], [CXR, -mu * eye(nz)]]) << -margin * eye(n + nz))
        if decay > 0:
            Ad = A + decay * eye(n)
            cons.append(Ad @ X + X @ Ad.T + B2 @ R + R.T @ B2.T << -margin * eye(n))
    if design in ("h2", "mixed"):
        obj = cp.Minimize(cp.sum(cp.multiply(C2.T @ C2, X)) + cp.sum(cp.multiply(D2.T @ D2, U)))
    elif gamma is None:
        obj = cp.Minimize(mu)
    else:
        obj = cp.Minimize(0)
    prob = cp.Problem(obj, cons)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        with warnings.catch_warnings():
            # "Solution may be inaccurate": the status says so, and the certificates decide.
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver="CLARABEL", **CLARABEL_OPTS)
        status = str(prob.status)
    except cp.error.SolverError as exc:
        status = f"solver_error: {exc}"
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out: dict[str, Any] = {"status": status, "solve_s": wall, "cpu_s": cpu}
    if status not in ("optimal", "optimal_inaccurate"):
        return out
    Xs = 0.5 * (X.value + X.value.T)
    Ks = np.linalg.solve(Xs.T, R.value.T).T
    out["K"] = su * Ks / sx[None, :]
    out["X"] = sx[:, None] * Xs * sx[None, :]
    out["cond_X"] = float(np.linalg.cond(Xs))
    out["h2"] = math.sqrt(max(prob.value, 0.0)) if design in ("h2", "mixed") else None
    if design in ("hinf", "mixed"):
        out["hinf"] = math.sqrt(max(float(mu.value if gamma is None else mu), 0.0))
    else:
        out["hinf"] = None
    return out


def _lqr_gain(model: AugmentedModel, cfg: DesignConfig) -> np.ndarray:
    import scipy.linalg as sla

    out = pad_output(weighted_output(cfg.lqr), model.n)
    Q, Rm = out.C.T @ out.C, out.D.T @ out.D
    if model.n > N_TRACKING:  # a small weight on the added states keeps the Riccati solvable
        Q = Q + np.diag(np.concatenate([np.zeros(N_TRACKING), np.full(model.n - N_TRACKING, 1e-8)]))
    try:
        P = sla.solve_continuous_are(model.A, model.B2, Q, Rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SynthesisError(
            f"[lqr] the Riccati equation has no stabilizing solution: {exc}"
        ) from None
    return -np.linalg.solve(Rm, model.B2.T @ P), np.linalg.inv(0.5 * (P + P.T))


# ------------------------------------------------------------------------------ synthesis


def synthesize_augmented(
    design: str,
    airframe: Airframe,
    config: DesignConfig | None = None,
    augmentation: Augmentation | None = None,
    box: RobustBox | None = None,
    *,
    gamma: float | None = None,
    requirements: Requirements | None = None,
) -> AugmentedResult:
    """Design on the augmented model (``box``: robustly over its vertices) and certify.

    Parameters
    ----------
    design
        "h2", "hinf", "mixed" or "lqr" (LQR only without a box).
    airframe
        The nominal airframe.
    config
        Weights and constraints (:class:`.design.DesignConfig`); its ``model``,
        ``robust`` and ``certify`` sections are used where the arguments are None.
    augmentation, box, requirements
        Override the configuration's sections.
    gamma
        H-infinity bound (mixed: default ``config.mixed_gamma``; hinf: None minimizes).

    Raises
    ------
    InfeasibleDesignError, CertificateFailedError, SynthesisError
    """
    cfg = config if config is not None else DesignConfig()
    aug = augmentation if augmentation is not None else cfg.model
    box = box if box is not None else cfg.robust
    req = requirements if requirements is not None else cfg.certify
    if design not in LMI_DESIGNS + ("lqr",):
        raise SynthesisError(f"unknown design {design!r}")
    if design == "lqr" and box is not None:
        raise SynthesisError(
            "the LQR baseline has no robust form; use h2, hinf or mixed with a box"
        )
    if box is not None and aug.rotor_lag_s == 0:
        aug = dataclasses.replace(
            aug, rotor_lag_s=math.sqrt(box.rotor_lag_s[0] * box.rotor_lag_s[1])
        )
    vertices = box.vertices() if box is not None else (nominal_vertex(aug),)
    if box is not None and not aug.has_rotors:
        raise SynthesisError("a robust design needs the rotor model (rotor_lag_s > 0)")
    t0 = time.perf_counter()
    models = [
        vertex_model(airframe, v, aug)
        if aug.has_rotors
        else augment(extended_model(v.airframe(airframe)), aug)
        for v in vertices
    ]
    nominal = augment(extended_model(airframe), aug)
    constrained = design in cfg.constraints.apply_to and design != "lqr"
    g_used = None
    if design == "lqr":
        c0 = time.process_time()
        K, X = _lqr_gain(nominal, cfg)
        sol = {
            "status": "optimal",
            "solve_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0,
            "h2": None,
            "hinf": None,
            "cond_X": float(np.linalg.cond(X)),
        }
    else:
        if design == "mixed":
            g_used = float(gamma if gamma is not None else cfg.mixed_gamma)
        elif design == "hinf":
            g_used = gamma if gamma is not None else cfg.hinf_gamma
        decay = getattr(cfg.decay_rate_1_s, design)
        sol = _solve_lmis(design, models, cfg, g_used, constrained, decay)
        if "K" not in sol:
            raise InfeasibleDesignError(
                f"{design} LMIs on the augmented model ({len(models)} vertex(es)) not solved "
                f"({sol['status']}): relax gamma (mixed_gamma), the constraints or the box"
            )
        K, X = sol["K"], sol["X"]
        if sol["cond_X"] > MAX_COND_X:
            raise CertificateFailedError(
                f"the Lyapunov matrix has condition number {sol['cond_X']:.2g}; not trusted"
            )
    bounds = {"h2": sol["h2"], "hinf": sol["hinf"]}
    # Certificates of the design model, vertex by vertex.
    z2 = pad_output(weighted_output(cfg.h2), nominal.n)
    zi = pad_output(weighted_output(cfg.hinf), nominal.n)
    per_vertex = []
    for v, mdl in zip(vertices, models, strict=True):
        ach = _achieved(mdl, K, z2, zi)
        for norm, b in bounds.items():
            if b is not None and ach[norm] > b * (1 + CERT_RTOL):
                raise CertificateFailedError(
                    f"achieved {norm} norm {ach[norm]:.6g} at vertex {v.to_dict()} exceeds the "
                    f"LMI bound {b:.6g}"
                )
        per_vertex.append({"parameters": v.to_dict(), "bounds": bounds, "achieved": ach})
    achieved = _achieved(nominal, K, z2, zi)
    cb = _constraint_certificate(models, K, X, cfg, constrained)
    margins = certify_margins(K, aug, airframe, box, req)
    solver = {
        "name": "CLARABEL" if design != "lqr" else "scipy.linalg.solve_continuous_are",
        "status": sol["status"],
        "solve_s": sol["solve_s"],
        "cpu_s": sol["cpu_s"],
        "total_s": time.perf_counter() - t0,
        "cond_X": sol["cond_X"],
        "vertices": len(models),
        "structure": "full",
    }
    result = AugmentedResult(
        design=design,
        K=K,
        model=aug.to_dict(),
        bounds=bounds,
        achieved=achieved,
        poles=np.linalg.eigvals(nominal.closed_loop(K)),
        airframe_hash=airframe.params_hash(),
        X=X,
        margins=margins,
        robust=None if box is None else {"box": box.to_dict(), "vertices": per_vertex},
        constraint_bounds=cb,
        solver=solver,
        gamma=bounds["hinf"] if design != "h2" else None,
        config=cfg.to_dict(),
    )
    log.info(
        "%s augmented design (%d vertices): bounds %s margins %s (%.1f s)",
        design,
        len(models),
        bounds,
        {k: margins[k] for k in ("rotor_lag_s", "delay_s")},
        solver["total_s"],
    )
    return result


def _achieved(mdl: AugmentedModel, K: np.ndarray, z2, zi) -> dict[str, Any]:
    Acl = mdl.closed_loop(K)
    sa = cert.spectral_abscissa(Acl)
    if sa >= 0:
        raise CertificateFailedError(
            f"the design-model closed loop is not Hurwitz (largest real part {sa:.3g})"
        )
    return {
        "h2": cert.h2_norm(Acl, mdl.B1, z2.C + z2.D @ K),
        "hinf": cert.hinf_norm(Acl, mdl.B1, zi.C + zi.D @ K),
        "spectral_abscissa": sa,
    }


def _constraint_certificate(models, K, X, cfg: DesignConfig, constrained: bool) -> dict:
    c = cfg.constraints
    n = X.shape[0]
    e0 = np.zeros(n)
    if c.initial_error:
        e0[:N_TRACKING] = c.initial_error
    level = cert.ellipsoid_level(e0, X) if np.any(e0) else 0.0
    alpha = c.alpha if constrained else max(level, 1e-300)
    decrease = max(cert.lyapunov_decrease(m.closed_loop(K), X) for m in models)
    u_sup = [float(cert.ellipsoid_support(K[i], X, alpha)) for i in range(N_INPUTS)]
    z_sup = {}
    for name in c.outputs:
        row = np.zeros(n)
        row[TRACKING_STATE_NAMES.index(name)] = 1.0
        z_sup[name] = float(cert.ellipsoid_support(row, X, alpha))
    if constrained:
        problems = []
        if decrease >= 0:
            problems.append(f"the ellipsoid is not invariant at every vertex ({decrease:.3g})")
        if level > alpha * (1 + CERT_RTOL):
            problems.append(f"e0 lies outside the ellipsoid (level {level:.6g} > {alpha:g})")
        problems += [
            f"|du_{i + 1}| reaches {v:.6g} > {c.input_max_rad_s:g} rad/s"
            for i, v in enumerate(u_sup)
            if v > c.input_max_rad_s * (1 + CERT_RTOL)
        ]
        problems += [
            f"|{k}| reaches {v:.6g} > {c.outputs[k]:g}"
            for k, v in z_sup.items()
            if v > c.outputs[k] * (1 + CERT_RTOL)
        ]
        if problems:
            raise CertificateFailedError("constraint certificate fails: " + "; ".join(problems))
    return {
        "enforced": constrained,
        "alpha": float(alpha),
        "initial_level": float(level),
        "lyapunov_max_eig": decrease,
        "inputs_rad_s": u_sup,
        "outputs": z_sup,
        "input_max_rad_s": c.input_max_rad_s,
        "output_max": dict(c.outputs),
    }


# ------------------------------------------------------------------------------ margins


#: Sweeps of the tolerated rotor lag and delay, s (the largest values are lower bounds).
LAG_SWEEP_S = np.concatenate([np.linspace(0.001, 0.1, 34), np.linspace(0.105, 0.5, 40)])
DELAY_SWEEP_S = np.linspace(0.0, 0.25, 51)


def certify_margins(
    K: np.ndarray,
    aug: Augmentation,
    airframe: Airframe,
    box: RobustBox | None,
    req: Requirements | None = None,
    *,
    measure_rotors: bool = False,
) -> dict[str, Any]:
    """Margins of the law as it runs (observer, delay states) on the true plant.

    Stability at every vertex and on the grid (with the model's delay as a 6th-order Pade
    approximant); the largest rotor time constant (nominal mass and cable, model delay) and
    loop delay (nominal plant; the hold's half period counted apart) up to which the loop
    stays stable; disk margins at each rotor input and all at once (nominal plant, exact
    delay). Raises :class:`.synthesis.CertificateFailedError` when a requirement is missed.
    """
    from quadpayload.sim.plant.model import Plant, linearize

    req = req or Requirements()
    t0 = time.perf_counter()
    tau0 = aug.rotor_lag_s
    lin_cache: dict[tuple[float, float], Any] = {}

    def lin(m: float, c: float):
        key = (m, c)
        if key not in lin_cache:
            lin_cache[key] = linearize(Plant.from_airframe(Vertex(m, c, 0).airframe(airframe)))
        return lin_cache[key]

    def abscissa(m: float, c: float, tau: float, delay: float) -> float:
        L = lin(m, c)
        return mg.spectral_abscissa(
            mg.closed_loop_matrix(
                L.A, L.B, K, aug, rotor_lag_s=tau, delay_s=delay, measure_rotors=measure_rotors
            )
        )

    h0 = aug.model_delay_s
    nominal_sa = abscissa(1.0, 1.0, tau0, h0)
    if nominal_sa >= 0:
        raise CertificateFailedError(
            f"margin certificate fails: the law's loop is unstable on the nominal plant "
            f"(largest real part {nominal_sa:.3g})"
        )
    checked = {}
    if box is not None:
        for name, pts in (("vertices", box.vertices()), ("grid", box.grid(req.grid_points))):
            worst = max(
                (abscissa(v.payload_mass_scale, v.cable_length_scale, v.rotor_lag_s, h0), v)
                for v in pts
            )
            checked[name] = {
                "points": len(pts),
                "max_real_part": worst[0],
                "worst": worst[1].to_dict(),
            }
            if worst[0] >= 0:
                raise CertificateFailedError(
                    f"margin certificate fails: unstable at the {name} point "
                    f"{worst[1].to_dict()} (largest real part {worst[0]:.3g})"
                )
    lag, lag_capped = mg.largest_stable(lambda t: abscissa(1.0, 1.0, t, h0) < 0, LAG_SWEEP_S)
    rotor = tau0 if tau0 > 0 else 0.0
    delay, delay_capped = mg.largest_stable(
        lambda h: abscissa(1.0, 1.0, rotor, h + aug.hold_delay_s) < 0, DELAY_SWEEP_S
    )
    L0 = lin(1.0, 1.0)
    Acl = mg.closed_loop_matrix(
        L0.A, L0.B, K, aug, rotor_lag_s=rotor, delay_s=h0, measure_rotors=measure_rotors
    )
    loop = mg.law_loop(
        L0.A, L0.B, K, aug, rotor_lag_s=rotor, delay_s=h0, measure_rotors=measure_rotors
    )
    dm = mg.disk_margins(loop, extra_rad_s=np.abs(np.linalg.eigvals(Acl).imag))
    out = {
        "rotor_lag_s": lag,
        "rotor_lag_capped": lag_capped,
        "delay_s": delay,
        "delay_capped": delay_capped,
        "disk_gain_db": min(dm.loop_gain_db),
        "disk_phase_deg": min(dm.loop_phase_deg),
        "disk_loop_at_a_time": [
            {"input": f"u{i + 1}", "alpha": a, "gain_db": g, "phase_deg": p, "peak_rad_s": w}
            for i, (a, g, p, w) in enumerate(
                zip(dm.loop_alpha, dm.loop_gain_db, dm.loop_phase_deg, dm.peak_rad_s, strict=True)
            )
        ],
        "disk_all_at_once": {
            "alpha": dm.all_alpha,
            "gain_db": dm.all_gain_db,
            "phase_deg": dm.all_phase_deg,
            "peak_rad_s": dm.all_peak_rad_s,
        },
        "nominal_max_real_part": nominal_sa,
        "rotor_source": "esc" if measure_rotors else "observer",
        "evaluated_at": {
            "rotor_lag_s": rotor,
            "delay_s": aug.delay_s,
            "hold_delay_s": aug.hold_delay_s,
        },
        **checked,
        "time_s": time.perf_counter() - t0,
    }
    misses = []
    if lag < req.min_rotor_lag_s:
        misses.append(f"tolerated rotor lag {lag * 1e3:.1f} ms < {req.min_rotor_lag_s * 1e3:g} ms")
    if delay < req.min_delay_s:
        misses.append(f"tolerated delay {delay * 1e3:.1f} ms < {req.min_delay_s * 1e3:g} ms")
    if out["disk_gain_db"] < req.min_disk_gain_db:
        misses.append(
            f"disk gain margin {out['disk_gain_db']:.2f} dB < {req.min_disk_gain_db:g} dB"
        )
    if out["disk_phase_deg"] < req.min_disk_phase_deg:
        misses.append(
            f"disk phase margin {out['disk_phase_deg']:.1f} deg < {req.min_disk_phase_deg:g} deg"
        )
    if misses:
        raise CertificateFailedError("margin certificate fails: " + "; ".join(misses))
    return _finite(out)


def _finite(o: Any) -> Any:
    """Plain JSON data: an infinite margin (a disk of size >= 2) is written as null."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    if isinstance(o, float | np.floating):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.bool_):
        return bool(o)
    return o
