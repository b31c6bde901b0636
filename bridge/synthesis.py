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
``w = s_u w_s``; see :class:`bridge.design.Scaling`) and every result is certified with
:mod:`bridge.certificates` before it is returned: a result that fails its certificate
raises :class:`CertificateFailedError` instead of being handed to the flight code.

Problems are built once per structure with cvxpy Parameters (DPP), so a re-solve for
another airframe, weight values or gamma skips cvxpy's canonicalization. Where the plant and
the weights decouple into input-disjoint blocks, the LMIs are solved per block (see
:func:`_decoupled_split`; ``decouple=False`` for the full problem).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_params import Airframe, QuadPayloadError, atomic_write_text

from . import certificates as cert
from .design import (
    EXTENDED_STATE_NAMES,
    DesignConfig,
    DesignConfigError,
    config_from_dict,
)
from .tracking import (
    N_EXT,
    N_IN,
    ExtendedModel,
    Output,
    constraint_output,
    extended_model,
    weighted_output,
)

log = logging.getLogger(__name__)

DESIGNS: tuple[str, ...] = ("h2", "hinf", "mixed", "lqr")
SOLVERS: tuple[str, ...] = ("CLARABEL", "SCS")
#: Relative slack allowed between an LMI bound and the independently computed value.
CERT_RTOL = 1e-6
#: Scaled Lyapunov matrices worse conditioned than this are refused (see docs/synthesis.md).
MAX_COND_X = 1e9
JSON_FORMAT = "quadpayload-gains/1"


class SynthesisError(QuadPayloadError, ValueError):
    """A design could not be made; the message says what to change."""


class InfeasibleDesignError(SynthesisError):
    """The LMI set is infeasible; the message names the set and the bound to relax."""


class CertificateFailedError(SynthesisError):
    """The solver returned a solution whose gain fails an independent check."""


class GainsFileError(QuadPayloadError, ValueError):
    """A gains JSON file is malformed (shape, non-finite entries, unknown design...)."""


# --------------------------------------------------------------------------------------
# Result


@dataclass(frozen=True)
class DesignResult:
    """One synthesized gain with its bounds, certificates and provenance.

    Attributes
    ----------
    design
        "h2", "hinf", "mixed" or "lqr".
    K
        4 x 19 gain: ``du = K ebar`` (rad/s, model rotor order u1..u4; ebar as in
        :mod:`bridge.tracking`). The control is ``u = u_d + K ebar``.
    bounds
        LMI bounds ``{"h2": float | None, "hinf": float | None}`` (None where the design
        does not bound that norm).
    achieved
        ``{"h2": ||T_z2w||_2, "hinf": ||T_zinf w||_inf}`` of the closed loop, computed
        independently (Gramian, Hamiltonian bisection) with the configured weights.
    poles
        Closed-loop eigenvalues of ``Abar - Bu K`` (19, complex).
    airframe_hash
        :meth:`firmware_params.Airframe.params_hash` of the airframe designed for.
    X
        Lyapunov matrix (19 x 19, unscaled): ``(Abar - Bu K) X + X (...)' < 0``; the
        ellipsoid is {e : e' X^-1 e <= constraint_bounds["alpha"]}.
    constraint_bounds
        Exact support-function bounds over that ellipsoid: ``inputs_rad_s`` (max |du_i|),
        ``outputs`` (name -> max |zc_j|), ``alpha``, ``enforced`` (whether the LMIs imposed
        them), ``input_max_rad_s`` and ``output_max`` (the configured limits),
        ``initial_level`` (e0' X^-1 e0).
    solver
        ``name``, ``status``, ``canonicalize_s``, ``solve_s``, ``total_s``, ``cond_X``.
    gamma
        The gamma the H-infinity LMI used (None for h2/lqr).
    config
        The design configuration (plain data, see :meth:`DesignConfig.to_dict`).
    """

    design: str
    K: np.ndarray
    bounds: dict[str, float | None]
    achieved: dict[str, float]
    poles: np.ndarray
    airframe_hash: str
    X: np.ndarray
    constraint_bounds: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)
    gamma: float | None = None
    config: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        """The gains file's text (JSON; complex poles as [re, im] pairs)."""
        data = {
            "format": JSON_FORMAT,
            "design": self.design,
            "K": self.K.tolist(),
            "bounds": self.bounds,
            "achieved": self.achieved,
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "airframe_hash": self.airframe_hash,
            "gamma": self.gamma,
            "solver": self.solver,
            "times_s": {k: self.solver.get(k) for k in ("canonicalize_s", "solve_s", "total_s")},
            "constraint_bounds": self.constraint_bounds,
            "X": self.X.tolist(),
            "config": self.config,
            "state_names": list(EXTENDED_STATE_NAMES),
            "input_names": ["u1", "u2", "u3", "u4"],
        }
        return json.dumps(data, indent=1)

    @classmethod
    def from_json(cls, text: str) -> DesignResult:
        """Parse and validate a gains file's text.

        Raises
        ------
        GainsFileError
            If it is not JSON, lacks a key, has an unknown design, or K is not a finite
            4 x 19 matrix (likewise X 19 x 19, poles 19 pairs).
        """
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, TypeError) as exc:
            raise GainsFileError(f"not a JSON gains file: {exc}") from None
        if not isinstance(data, dict):
            raise GainsFileError("a gains file must hold a JSON object")
        missing = [
            k
            for k in ("design", "K", "bounds", "achieved", "poles", "airframe_hash")
            if k not in data
        ]
        if missing:
            raise GainsFileError(
                f"missing key{'s' if len(missing) > 1 else ''}: {', '.join(missing)}"
            )
        design = data["design"]
        if design not in DESIGNS:
            raise GainsFileError(f"unknown design {design!r}; expected one of {', '.join(DESIGNS)}")
        K = _matrix(data["K"], (N_IN, N_EXT), "K")
        X = _matrix(data.get("X", np.eye(N_EXT).tolist()), (N_EXT, N_EXT), "X")
        poles_raw = _matrix(data["poles"], (N_EXT, 2), "poles")
        bounds = _norm_dict(data["bounds"], "bounds", allow_none=True)
        achieved = _norm_dict(data["achieved"], "achieved", allow_none=False)
        if not isinstance(data["airframe_hash"], str):
            raise GainsFileError("airframe_hash must be a string")
        gamma = data.get("gamma")
        if gamma is not None and not (isinstance(gamma, int | float) and math.isfinite(gamma)):
            raise GainsFileError("gamma must be a finite number or null")
        config = data.get("config", {})
        if config:
            try:
                config_from_dict(config)
            except DesignConfigError as exc:
                raise GainsFileError(f"config: {exc}") from None
        return cls(
            design=design,
            K=K,
            bounds=bounds,
            achieved=achieved,
            poles=poles_raw[:, 0] + 1j * poles_raw[:, 1],
            airframe_hash=data["airframe_hash"],
            X=X,
            constraint_bounds=dict(data.get("constraint_bounds", {})),
            solver=dict(data.get("solver", {})),
            gamma=None if gamma is None else float(gamma),
            config=config,
        )

    def save(self, path: str | Path) -> None:
        """Write the gains file atomically."""
        atomic_write_text(path, self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | Path) -> DesignResult:
        """Read and validate a gains file (see :meth:`from_json`)."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise GainsFileError(f"{path}: cannot read: {exc}") from None
        try:
            return cls.from_json(text)
        except GainsFileError as exc:
            raise GainsFileError(f"{path}: {exc}") from None

    def design_config(self) -> DesignConfig:
        """The configuration the gain was made with."""
        return config_from_dict(self.config) if self.config else DesignConfig()


def _matrix(value: Any, shape: tuple[int, int], name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise GainsFileError(f"{name} must be a numeric matrix of shape {shape}") from None
    if arr.shape != shape:
        raise GainsFileError(
            f"{name} must have shape {shape[0]}x{shape[1]}, got "
            f"{'x'.join(map(str, arr.shape)) or 'a scalar'}"
        )
    if not np.all(np.isfinite(arr)):
        raise GainsFileError(f"{name} contains NaN or inf")
    return arr


def _norm_dict(value: Any, name: str, *, allow_none: bool) -> dict[str, float | None]:
    if not isinstance(value, dict) or set(value) != {"h2", "hinf"}:
        raise GainsFileError(f"{name} must be an object with keys h2 and hinf")
    out: dict[str, float | None] = {}
    for k, v in value.items():
        if v is None and allow_none:
            out[k] = None
        elif isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            out[k] = float(v)
        else:
            raise GainsFileError(
                f"{name}.{k} must be a finite number{' or null' if allow_none else ''}, got {v!r}"
            )
    return out


# --------------------------------------------------------------------------------------
# Scaled problem data


@dataclass(frozen=True)
class _Scaled:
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


def _scaled(model: ExtendedModel, cfg: DesignConfig, *, scale: bool) -> _Scaled:
    sx = cfg.scaling.state_vector() if scale else np.ones(N_EXT)
    su = cfg.scaling.input_rad_s if scale else 1.0
    inv = 1.0 / sx
    z2, zi = weighted_output(cfg.h2), weighted_output(cfg.hinf)
    c = cfg.constraints
    e0 = np.asarray(c.initial_error, dtype=float)
    zc_index = tuple(EXTENDED_STATE_NAMES.index(n) for n in c.outputs)
    C2 = z2.C * sx[None, :]
    D2 = z2.D * su
    return _Scaled(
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
class _Built:
    problem: Any
    params: dict[str, Any]
    vars: dict[str, Any]


_CACHE: OrderedDict[tuple, _Built] = OrderedDict()
_CACHE_SIZE = 16
#: A cached problem holds its parameter values and solution: one synthesis at a time.
_LOCK = threading.RLock()


def clear_problem_cache() -> None:
    """Forget the cached parametrized problems (the next solve canonicalizes again)."""
    _CACHE.clear()


def _key(design: str, s: _Scaled, cfg: DesignConfig, constrained: bool, min_gamma: bool) -> tuple:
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


def _build(
    design: str,
    with_decay: bool,
    n_zi: int,
    zc_index: tuple[int, ...],
    with_e0: bool,
    constrained: bool,
    min_gamma: bool,
    margin: float,
) -> _Built:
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

    n, m = N_EXT, N_IN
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
    return _Built(problem, P, V)


def _get_problem(key: tuple, reuse: bool) -> _Built:
    if reuse and key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    built = _build_split(*key[1:]) if key[0] == "split" else _build(*key)
    if reuse:
        _CACHE[key] = built
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return built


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
    if np.linalg.matrix_rank(out.D.T @ out.D) < N_IN:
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
        blocks (default; see :func:`_decoupled_split` and docs/synthesis.md): exact without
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
        raise SynthesisError("config must be a DesignConfig (see bridge.design)")
    if gamma is not None and not (math.isfinite(gamma) and gamma > 0):
        raise SynthesisError(f"gamma must be a positive finite number, got {gamma!r}")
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
        and np.linalg.matrix_rank(weighted_output(cfg.hinf).D) < N_IN
    ):
        raise SynthesisError(
            "[hinf] input = 0 without constraints: the noise enters with the inputs, so the "
            "H-infinity bound can be pushed to 0 by ever larger gains; set [hinf] input > 0 "
            "or apply the constraints to hinf"
        )
    s = _scaled(model, cfg, scale=scale)
    decay = getattr(cfg.decay_rate_1_s, design)
    if structure:
        split = _split_for(s)
    else:
        split = _decoupled_split(s, constrained) if decouple else None
    with _LOCK:
        return _synthesize_locked(
            design,
            airframe,
            cfg,
            model,
            s,
            split,
            constrained,
            use_min,
            g_used,
            decay,
            solver_name,
            scale,
            reuse,
        )


def _synthesize_locked(
    design: str,
    airframe: Airframe,
    cfg: DesignConfig,
    model: ExtendedModel,
    s: _Scaled,
    split: _Split | None,
    constrained: bool,
    use_min: bool,
    g_used: float | None,
    decay: float,
    solver_name: str,
    scale: bool,
    reuse: bool,
) -> DesignResult:
    t0 = time.perf_counter()
    if split is None:
        built = _get_problem(_key(design, s, cfg, constrained, use_min), reuse)
        _set_params(built, s, cfg, g_used, decay)
    else:
        built = _split_problem(design, s, split, cfg, constrained, use_min, g_used, decay, reuse)
    status, t_canon, t_solve = _solve(built, solver_name)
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
        built = _get_problem(_key(design, s, cfg, constrained, use_min), reuse)
        _set_params(built, s, cfg, g_used, decay)
        status, t_canon, t_solve = _solve(built, solver_name)
        t_total = time.perf_counter() - t0
    if status not in ("optimal", "optimal_inaccurate"):
        if split is not None:
            # The split also asks the ellipsoid to hold the mirrored step; say so if the
            # full problem would have been feasible.
            full = _get_problem(_key(design, s, cfg, constrained, use_min), True)
            _set_params(full, s, cfg, g_used, decay)
            if _solve(full, solver_name)[0] in ("optimal", "optimal_inaccurate"):
                raise InfeasibleDesignError(
                    f"{design} LMIs infeasible with the even/odd split (which also needs the "
                    "step turned by 180 degrees inside the ellipsoid) but feasible without: "
                    "use structure=False, or relax gamma or the constraints"
                )
        _explain_infeasible(design, cfg, s, g_used, constrained, solver_name, status)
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


def _set_params(
    built: _Built, s: _Scaled, cfg: DesignConfig, gamma: float | None, decay: float = 0.0
) -> None:
    alpha = cfg.constraints.alpha
    values = {
        "A": lambda: s.A,
        "Ad": lambda: s.A + decay * np.eye(N_EXT),
        "B2": lambda: s.B2,
        "B1B1": lambda: _sym(s.B1 @ s.B1.T),
        "Q2": lambda: _sym(s.Q2),
        "W2u": lambda: _sym(s.W2u),
        "Ci": lambda: s.Ci,
        "Di": lambda: s.Di,
        "umax2": lambda: np.full(N_IN, s.umax**2 / alpha),
        "zmax2": lambda: s.zmax**2 / alpha,
        "alpha": lambda: np.array([[alpha]]),
        "e0": lambda: s.e0.reshape(-1, 1),
        "mu": lambda: gamma**2,
    }
    for name, param in built.params.items():
        param.value = values[name]()


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


#: Clarabel settings (benchmarks/synthesis.py, levers "qdldl" and "refine"): the supernodal
#: faer LDL on one thread is 5-25 % cheaper in CPU time than the default qdldl here, and one
#: thread does not compete with the flight loop on the companion. Iterative refinement of the
#: KKT solves costs ~30 % of the solve for bounds that agree to 1e-7 (the certificates,
#: independent of the solver's accuracy, decide anyway). Tolerances stay at the defaults.
_CLARABEL_OPTS: dict[str, Any] = {
    "direct_solve_method": "faer",
    "max_threads": 1,
    "iterative_refinement_enable": False,
}


def _solve(built: _Built, solver_name: str) -> tuple[str, float, float]:
    import cvxpy as cp

    opts: dict[str, Any] = dict(_CLARABEL_OPTS) if solver_name == "CLARABEL" else {}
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
        if solver_name != "CLARABEL" or not _CLARABEL_OPTS or "Bad settings" not in str(exc):
            raise
        # An older clarabel without the faer solver or the thread setting: its defaults.
        log.warning("clarabel settings %s refused (%s); using its defaults", opts, exc)
        _CLARABEL_OPTS.clear()
        return _solve(built, solver_name)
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


def _explain_infeasible(
    design: str,
    cfg: DesignConfig,
    s: _Scaled,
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
        g_free = _min_gamma(s, cfg, False, solver_name)
        if gamma <= g_free:
            raise InfeasibleDesignError(
                f"H-infinity LMI (bounded real, Lemma {lemma}) infeasible at gamma = "
                f"{gamma:.4g}: relax gamma to more than {g_free:.4g}"
            )
        if constrained:
            g_con = _min_gamma(s, cfg, True, solver_name)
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
    s: _Scaled,
    cfg: DesignConfig,
    gamma: float | None,
    constrained: bool,
    solver_name: str,
) -> bool:
    built = _get_problem(
        _key(design, s, cfg, constrained, design == "hinf" and gamma is None), True
    )
    _set_params(built, s, cfg, gamma)
    status, *_ = _solve(built, solver_name)
    return status in ("optimal", "optimal_inaccurate")


def _min_gamma(s: _Scaled, cfg: DesignConfig, constrained: bool, solver_name: str) -> float:
    if not constrained and np.linalg.matrix_rank(s.Di) < N_IN:
        return 0.0  # without constraints or input weight the infimum is 0 (large gains)
    built = _get_problem(_key("hinf", s, cfg, constrained, True), True)
    _set_params(built, s, cfg, None)
    status, *_ = _solve(built, solver_name)
    if status not in ("optimal", "optimal_inaccurate"):
        return math.inf
    return math.sqrt(max(float(built.vars["mu"].value), 0.0))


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
    u_sup = [float(cert.ellipsoid_support(K[i], X, alpha)) for i in range(N_IN)]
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


# --------------------------------------------------------------------------------------
# Structure: the 180-degree symmetry of the airframe splits the LMIs in two

#: States that change sign when the airframe is turned by 180 degrees about body z
#: (horizontal motion, cable and tilt angles, horizontal integrals); the others (height,
#: yaw, height integral) do not.
_ODD_STATES = (
    "xP",
    "dxP",
    "yP",
    "dyP",
    "alpha",
    "dalpha",
    "beta",
    "dbeta",
    "phi",
    "dphi",
    "theta",
    "dtheta",
    "ixP",
    "iyP",
)


@dataclass(frozen=True)
class _Split:
    """Even/odd decomposition: states by index, inputs v = S du (S orthogonal)."""

    states: tuple[np.ndarray, ...]  # state indices per block ((even, odd) for the split)
    S: tuple[np.ndarray, ...]  # rows of the input rotation per block
    kind: str = "even/odd split"


def _gram_factor(G: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """M with M' M = G (rows for the nonzero eigenvalues only)."""
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    keep = w > tol * max(1.0, float(np.max(np.abs(w), initial=0.0)))
    return (np.sqrt(w[keep])[:, None] * V[:, keep].T) if keep.any() else np.zeros((0, G.shape[0]))


def _split_for(s: _Scaled, tol: float = 1e-9) -> _Split | None:
    """The even/odd split if the scaled problem data have the 180-degree symmetry, else None.

    The symmetry maps the state by D = diag(+-1) and swaps opposite rotors. When A, B and
    every weight are invariant, averaging any feasible point with its image gives a feasible
    point with the same cost that is block diagonal in (even, odd) coordinates, so the
    restriction to block-diagonal X and R loses nothing, except that the ellipsoid must then
    also contain the mirrored initial error (the step turned by 180 degrees).
    """
    odd = np.array([EXTENDED_STATE_NAMES.index(n) for n in _ODD_STATES])
    even = np.setdiff1d(np.arange(N_EXT), odd)
    d = np.ones(N_EXT)
    d[odd] = -1.0
    scale = max(1.0, float(np.abs(s.B2).max()))
    pair = []
    for i in range(N_IN):
        match = [
            j for j in range(N_IN) if np.allclose(d * s.B2[:, i], s.B2[:, j], atol=tol * scale)
        ]
        if len(match) != 1:
            return None
        pair.append(match[0])
    if any(pair[pair[i]] != i for i in range(N_IN)):
        return None
    rows_e, rows_o = [], []
    for i in range(N_IN):
        j = pair[i]
        if j < i:
            continue
        e = np.zeros(N_IN)
        e[i] += 1.0
        e[j] += 1.0
        rows_e.append(e / np.linalg.norm(e))
        if j != i:
            o = np.zeros(N_IN)
            o[i], o[j] = 1.0, -1.0
            rows_o.append(o / np.sqrt(2.0))
    Se, So = np.array(rows_e), np.array(rows_o).reshape(-1, N_IN)
    S = np.vstack([Se, So])

    def block_diag_ok(M: np.ndarray, ri, ci, rj, cj) -> bool:
        big = max(1.0, float(np.abs(M).max(initial=0.0)))
        return (
            np.abs(M[np.ix_(ri, cj)]).max(initial=0) <= tol * big
            and np.abs(M[np.ix_(rj, ci)]).max(initial=0) <= tol * big
        )

    if not block_diag_ok(s.A, even, even, odd, odd):
        return None
    B2r = s.B2 @ S.T
    ne = Se.shape[0]
    ie, io = np.arange(ne), np.arange(ne, N_IN)
    if not block_diag_ok(B2r, even, ie, odd, io) or not block_diag_ok(
        s.B1 @ s.B1.T, even, even, odd, odd
    ):
        return None
    for G in (s.Q2, s.Ci.T @ s.Ci):
        if not block_diag_ok(G, even, even, odd, odd):
            return None
    for W in (S @ s.W2u @ S.T, S @ (s.Di.T @ s.Di) @ S.T):
        if not block_diag_ok(W, ie, ie, io, io):
            return None
    if np.abs(s.Ci.T @ s.Di).max(initial=0) > 0:  # cross terms: keep the full formulation
        return None
    return _Split((even, odd), (Se, So))


def _decoupled_split(s: _Scaled, constrained: bool, tol: float = 1e-9) -> _Split | None:
    """The exact decoupling of the scaled problem data into input-disjoint blocks, or None.

    States are grouped by the nonzero pattern of A, B1 B1', C2x' C2x and Ci' Ci (connected
    components); two groups whose input row spaces (rows of B2 restricted to them) are not
    orthogonal are merged. The orthonormal bases of those row spaces, stacked, are an input
    rotation v = S du in which A, B2, B1 B1' and every weight are block diagonal. For the
    paper's airframe this gives a horizontal block (14 states: x and y chains, coupled through
    the rotors' horizontal forces; inputs w1 - w3, w2 - w4), height (3; collective) and yaw
    (2; w1 - w2 + w3 - w4).

    Without constraints a block-diagonal X and R lose nothing (flip the sign of one block's
    states and inputs: every LMI and the cost are invariant; average). With constraints the
    input bounds |du_i| and the step's level couple the blocks, so the blocks the step excites
    stay in one block (their correlation in X is what lets the ellipsoid hold the step; see
    docs/synthesis.md) and only the blocks it does not excite are split off: there the
    restriction is not exact in general, measured 3e-5 relative in the H-infinity bound.
    Returns None when the data do not decouple (or nothing would be split).
    """
    n = N_EXT
    pattern = np.abs(s.A) + np.abs(s.A.T)
    for G in (s.B1 @ s.B1.T, s.Q2, s.Ci.T @ s.Ci):
        pattern = pattern + np.abs(G)
    big = max(1.0, float(pattern.max()))
    adj = pattern > tol * big
    label = -np.ones(n, dtype=int)
    groups: list[list[int]] = []
    for start in range(n):
        if label[start] >= 0:
            continue
        label[start] = len(groups)
        todo, members = [start], []
        while todo:
            i = todo.pop()
            members.append(i)
            for j in np.flatnonzero(adj[i]):
                if label[j] < 0:
                    label[j] = label[start]
                    todo.append(int(j))
        groups.append(sorted(members))
    scale = max(1.0, float(np.abs(s.B2).max()))

    def row_space(idx: list[int]) -> np.ndarray:
        Bk = s.B2[idx]
        if not Bk.size:
            return np.zeros((0, N_IN))
        _, sv, Vt = np.linalg.svd(Bk, full_matrices=True)
        return Vt[: int(np.sum(sv > tol * scale))]

    merged = True
    while merged:  # merge groups that share input directions
        merged = False
        spaces = [row_space(g) for g in groups]
        for a in range(len(groups)):
            for b in range(a + 1, len(groups)):
                if (
                    spaces[a].size
                    and spaces[b].size
                    and np.abs(spaces[a] @ spaces[b].T).max() > tol
                ):
                    groups[a] = sorted(groups[a] + groups.pop(b))
                    merged = True
                    break
            if merged:
                break
    spaces = [row_space(g) for g in groups]
    if any(sp.shape[0] == 0 for sp in spaces) or sum(sp.shape[0] for sp in spaces) != N_IN:
        return None  # a group without inputs, or input directions that move nothing
    S = np.vstack(spaces)
    for W in (S @ s.W2u @ S.T, S @ (s.Di.T @ s.Di) @ S.T):
        off = W.copy()
        k = 0
        for sp in spaces:
            off[k : k + sp.shape[0], k : k + sp.shape[0]] = 0.0
            k += sp.shape[0]
        if np.abs(off).max(initial=0.0) > tol * max(1.0, float(np.abs(W).max(initial=0.0))):
            return None
    if np.abs(s.Ci.T @ s.Di).max(initial=0) > 0:
        return None
    if constrained and s.e0.size:
        excited = [k for k, g in enumerate(groups) if np.any(s.e0[g] != 0)]
        if len(excited) > 1:
            keep = [k for k in range(len(groups)) if k not in excited]
            groups = [sorted(sum((groups[k] for k in excited), []))] + [groups[k] for k in keep]
            spaces = [np.vstack([spaces[k] for k in excited])] + [spaces[k] for k in keep]
    if len(groups) < 2:
        return None
    return _Split(
        tuple(np.array(g) for g in groups), tuple(spaces), kind=f"{len(groups)} decoupled blocks"
    )


def _build_split(
    design: str,
    with_decay: bool,
    dims: tuple[tuple[int, int, int, int], ...],
    zc_index: tuple[tuple[int, ...], ...],
    e0_blocks: tuple[bool, ...],
    with_e0: bool,
    constrained: bool,
    min_gamma: bool,
    margin: float,
    perm: tuple[int, ...],
    s_rows: tuple[tuple[tuple[float, ...], ...], ...],
) -> _Built:
    """The same LMIs as :func:`_build`, one set per block (even, odd) of the split.

    ``dims[b] = (n_b, m_b, nzi_b, unused)``; ``perm`` lists the full state index of each block
    state (even first); X and R of the full problem are returned as expressions.
    """
    import cvxpy as cp

    P: dict[str, Any] = {}
    V: dict[str, Any] = {}
    cons: list[Any] = []
    cost = 0
    need_u = design in ("h2", "mixed") or constrained
    if design in ("hinf", "mixed"):
        if min_gamma:
            mu = cp.Variable(name="mu", nonneg=True)
            V["mu"] = mu
        else:
            mu = cp.Parameter(name="mu", nonneg=True)
            P["mu"] = mu
    if constrained:
        P["umax2"] = cp.Parameter(N_IN, name="umax2", nonneg=True)
    Xb, Rb, Ub, t_e0 = [], [], [], []
    for b, (n, m, nzi, _) in enumerate(dims):
        eye = np.eye
        A = P[f"A{b}"] = cp.Parameter((n, n), name=f"A{b}")
        B2 = P[f"B2{b}"] = cp.Parameter((n, m), name=f"B2{b}")
        BB = P[f"B1B1{b}"] = cp.Parameter((n, n), name=f"B1B1{b}", PSD=True)
        X = cp.Variable((n, n), symmetric=True, name=f"X{b}")
        R = cp.Variable((m, n), name=f"R{b}")
        Xb.append(X)
        Rb.append(R)
        AXR = A @ X + X @ A.T + B2 @ R + R.T @ B2.T + BB
        if need_u:
            U = cp.Variable((m, m), symmetric=True, name=f"U{b}")
            Ub.append(U)
            if constrained and with_e0 and e0_blocks[b]:
                # The step's level in the same cone as the inputs, as in _build.
                e0 = P[f"e0{b}"] = cp.Parameter((n, 1), name=f"e0{b}")
                t = cp.Variable((1, 1), name=f"t{b}", nonneg=True)
                c = cp.Variable((m, 1), name=f"c{b}")
                t_e0.append(t)
                cons.append(
                    cp.bmat([[U, c, R], [c.T, t, e0.T], [R.T, e0, X]]) >> margin * eye(n + m + 1)
                )
            else:
                cons.append(cp.bmat([[U, R], [R.T, X]]) >> margin * eye(n + m))
        else:
            cons.append(X >> margin * eye(n))
        if design in ("h2", "mixed"):
            Q2 = P[f"Q2{b}"] = cp.Parameter((n, n), name=f"Q2{b}", PSD=True)
            W2 = P[f"W2u{b}"] = cp.Parameter((m, m), name=f"W2u{b}", PSD=True)
            cost = cost + cp.sum(cp.multiply(Q2, X)) + cp.sum(cp.multiply(W2, Ub[b]))
        if design == "h2":
            cons.append(AXR << -margin * eye(n))
        if with_decay:
            Ad = P[f"Ad{b}"] = cp.Parameter((n, n), name=f"Ad{b}")
            cons.append(Ad @ X + X @ Ad.T + B2 @ R + R.T @ B2.T << -margin * eye(n))
        if design in ("hinf", "mixed"):
            if nzi:
                Ci = P[f"Ci{b}"] = cp.Parameter((nzi, n), name=f"Ci{b}")
                Di = P[f"Di{b}"] = cp.Parameter((nzi, m), name=f"Di{b}")
                CXR = Ci @ X + Di @ R
                cons.append(
                    cp.bmat([[AXR, CXR.T], [CXR, -mu * eye(nzi)]]) << -margin * eye(n + nzi)
                )
            else:
                cons.append(AXR << -margin * eye(n))
        if constrained:
            if zc_index[b]:
                zm = P[f"zmax2{b}"] = cp.Parameter(len(zc_index[b]), name=f"zmax2{b}", nonneg=True)
                cons.append(cp.hstack([X[i, i] for i in zc_index[b]]) <= zm)
    if constrained:
        # |du_i|^2 over the ellipsoid = (S' blockdiag(U_b) S)_ii, linear in the U_b
        Sb = [np.array(rows) for rows in s_rows]
        diag = sum(cp.sum(cp.multiply(Sb[b], Ub[b] @ Sb[b]), axis=0) for b in range(len(dims)))
        cons.append(diag <= P["umax2"])
        if t_e0:
            P["alpha"] = cp.Parameter(name="alpha", nonneg=True)
            cons.append(sum(t[0, 0] for t in t_e0) <= P["alpha"])
    if design in ("h2", "mixed"):
        objective = cp.Minimize(cost)
    elif design == "hinf" and min_gamma:
        objective = cp.Minimize(mu)
    else:
        objective = cp.Minimize(0)
    problem = cp.Problem(objective, cons)
    if not problem.is_dpp():  # pragma: no cover - guards edits of the formulation
        raise RuntimeError("split synthesis problem is not DPP")
    # Full X and R (scaled coordinates) for the caller, as expressions.
    n_tot = sum(d[0] for d in dims)
    Pm = np.zeros((n_tot, N_EXT))
    Pm[np.arange(n_tot), list(perm)] = 1.0
    nb = len(dims)
    Xd = cp.bmat(
        [
            [Xb[i] if i == j else np.zeros((dims[i][0], dims[j][0])) for j in range(nb)]
            for i in range(nb)
        ]
    )
    Rd = cp.bmat(
        [
            [Rb[i] if i == j else np.zeros((dims[i][1], dims[j][0])) for j in range(nb)]
            for i in range(nb)
        ]
    )
    V["Xblocks"], V["Rblocks"] = Xb, Rb
    V["X"] = Pm.T @ Xd @ Pm
    V["Rrot"] = Rd @ Pm  # v = S du coordinates; R = S' Rrot
    return _Built(problem, P, V)


def _split_data(s: _Scaled, sp: _Split, decay: float) -> dict[str, np.ndarray]:
    """Parameter values of the split problem."""
    vals: dict[str, np.ndarray] = {}
    for b in range(len(sp.states)):
        idx = sp.states[b]
        Sb = sp.S[b]
        vals[f"A{b}"] = s.A[np.ix_(idx, idx)]
        vals[f"Ad{b}"] = vals[f"A{b}"] + decay * np.eye(idx.size)
        vals[f"B2{b}"] = s.B2[idx] @ Sb.T
        vals[f"B1B1{b}"] = _sym((s.B1 @ s.B1.T)[np.ix_(idx, idx)])
        vals[f"Q2{b}"] = _sym(s.Q2[np.ix_(idx, idx)])
        vals[f"W2u{b}"] = _sym(Sb @ s.W2u @ Sb.T)
        # An output with the same Gram matrix gives the same norms (z only enters as z'z).
        Gx = (s.Ci.T @ s.Ci)[np.ix_(idx, idx)]
        Gu = Sb @ (s.Di.T @ s.Di) @ Sb.T
        Mx, Mu = _gram_factor(Gx), _gram_factor(Gu)
        vals[f"Ci{b}"] = np.vstack([Mx, np.zeros((Mu.shape[0], idx.size))])
        vals[f"Di{b}"] = np.vstack([np.zeros((Mx.shape[0], Sb.shape[0])), Mu])
        local = {int(j): k for k, j in enumerate(idx)}
        zc = [local[i] for i in s.zc_index if i in local]
        vals[f"zc{b}"] = np.array(zc, dtype=int)
        vals[f"zmax2{b}"] = np.array(
            [s.zmax[k] ** 2 for k, i in enumerate(s.zc_index) if i in local]
        )
        if s.e0.size:
            vals[f"e0{b}"] = s.e0[idx].reshape(-1, 1)
    return vals


def _split_problem(
    design: str,
    s: _Scaled,
    split: _Split,
    cfg: DesignConfig,
    constrained: bool,
    use_min: bool,
    gamma: float | None,
    decay: float,
    reuse: bool,
) -> _Built:
    vals = _split_data(s, split, decay)
    dims = tuple(
        (split.states[b].size, split.S[b].shape[0], vals[f"Ci{b}"].shape[0], 0)
        for b in range(len(split.states))
    )
    with_e0 = constrained and s.e0.size > 0
    e0_blocks = tuple(
        bool(with_e0 and np.any(vals[f"e0{b}"] != 0)) for b in range(len(split.states))
    )
    zc = tuple(
        tuple(vals[f"zc{b}"].tolist()) if constrained else () for b in range(len(split.states))
    )
    perm = tuple(int(i) for i in np.concatenate(split.states))
    key = (
        "split",
        design,
        decay > 0,
        dims,
        zc,
        e0_blocks,
        with_e0,
        constrained,
        use_min,
        cfg.margin,
        perm,
        tuple(tuple(tuple(float(v) for v in row) for row in Sb) for Sb in split.S),
    )
    built = _get_problem(key, reuse)
    alpha = cfg.constraints.alpha
    for name, param in built.params.items():
        if name == "umax2":
            param.value = np.full(N_IN, s.umax**2 / alpha)
        elif name == "alpha":
            param.value = alpha
        elif name == "mu":
            param.value = gamma**2
        elif name.startswith("zmax2"):
            param.value = vals[name] / alpha
        else:
            param.value = vals[name]
    return built
