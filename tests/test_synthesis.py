"""Specification of the LMI synthesis: stability, bounds vs independent norms, Riccati optima,
constraint certificates, Lemma 3's ordering, errors, and the gains file."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.optimize as sopt

from quadpayload.bridge.control import certificates as cert
from quadpayload.bridge.control.design import (
    Constraints,
    DecayRates,
    DesignConfig,
    Weights,
)
from quadpayload.bridge.control.synthesis import (
    CertificateFailedError,
    DesignResult,
    GainsFileError,
    InfeasibleDesignError,
    SynthesisError,
    check_result,
    synthesize,
)
from quadpayload.bridge.control.tracking import extended_model, weighted_output
from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import TRACKING_STATE_NAMES

DESIGNS = ("h2", "hinf", "mixed", "lqr")
N_YAW_RATE = TRACKING_STATE_NAMES.index("dpsi")


@pytest.fixture(scope="module")
def model(airframe):
    return extended_model(airframe)


@pytest.fixture(scope="module")
def results(airframe):
    return {d: synthesize(d, airframe) for d in DESIGNS}


def _riccati_data(model, weights):
    out = weighted_output(weights)
    return model.Abar, model.Bw, -model.Bu, out.C, out.D


# -- every design --------------------------------------------------------------------


@pytest.mark.parametrize("design", DESIGNS)
def test_closed_loop_is_hurwitz_and_matches_the_reported_poles(results, model, design):
    res = results[design]
    assert res.K.shape == (4, 19) and np.all(np.isfinite(res.K))
    acl = model.Abar - model.Bu @ res.K
    assert cert.spectral_abscissa(acl) < 0
    np.testing.assert_allclose(
        np.sort_complex(res.poles), np.sort_complex(np.linalg.eigvals(acl)), atol=1e-8
    )


@pytest.mark.parametrize("design", DESIGNS)
def test_achieved_norms_are_within_the_lmi_bounds(results, model, design):
    res = results[design]
    cfg = DesignConfig()
    acl = model.Abar - model.Bu @ res.K
    z2, zi = weighted_output(cfg.h2), weighted_output(cfg.hinf)
    # Not the certificates' own functions (they computed `achieved`): the H2 norm from the
    # observability Gramian, the H-infinity norm as the peak of a frequency sweep refined
    # by a bounded scalar search.
    assert res.achieved["h2"] == pytest.approx(
        _h2_by_observability_gramian(acl, model.Bw, z2.C + z2.D @ res.K), rel=1e-6
    )
    assert res.achieved["hinf"] == pytest.approx(
        _hinf_by_frequency_search(acl, model.Bw, zi.C + zi.D @ res.K), rel=1e-6
    )
    for norm in ("h2", "hinf"):
        if res.bounds[norm] is not None:
            assert res.achieved[norm] <= res.bounds[norm] * (1 + 1e-6)
    expected = {"h2": ("h2",), "hinf": ("hinf",), "mixed": ("h2", "hinf"), "lqr": ()}[design]
    assert {k for k, v in res.bounds.items() if v is not None} == set(expected)


def _h2_by_observability_gramian(A, B, C) -> float:
    """sqrt(trace(B' Wo B)) with A' Wo + Wo A + C' C = 0."""
    Wo = sla.solve_continuous_lyapunov(A.T, -C.T @ C)
    return float(np.sqrt(np.trace(B.T @ Wo @ B)))


def _hinf_by_frequency_search(A, B, C) -> float:
    """max over omega of the largest singular value of C (j omega - A)^-1 B."""
    n = A.shape[0]

    def sigma(w: float) -> float:
        return float(sla.svdvals(C @ np.linalg.solve(1j * w * np.eye(n) - A, B))[0])

    grid = np.concatenate([[0.0], np.logspace(-4, 4, 4000)])
    values = [sigma(w) for w in grid]
    k = int(np.argmax(values))
    if k == 0:
        return values[0]
    lo, hi = grid[k - 1], grid[min(k + 1, len(grid) - 1)]
    best = sopt.minimize_scalar(lambda w: -sigma(w), bounds=(lo, hi), method="bounded",
                                options={"xatol": 1e-10 * hi})  # fmt: skip
    return max(values[k], -best.fun)


def test_hinf_norm_by_bisection_agrees_with_a_dense_frequency_sweep(results, model):
    cfg = DesignConfig()
    zi = weighted_output(cfg.hinf)
    for design in ("h2", "mixed"):
        K = results[design].K
        acl = model.Abar - model.Bu @ K
        c = zi.C + zi.D @ K
        sweep = max(cert.sigma_max(acl, model.Bw, c, w) for w in np.logspace(-4, 3, 3000))
        norm = cert.hinf_norm(acl, model.Bw, c)
        assert sweep <= norm * (1 + 1e-7)
        assert norm <= sweep * 1.01


# -- Riccati comparisons -------------------------------------------------------------


def test_h2_design_reaches_the_riccati_optimum(results, model):
    _, optimum = cert.h2_riccati_optimum(*_riccati_data(model, DesignConfig().h2))
    assert results["h2"].achieved["h2"] == pytest.approx(optimum, rel=0.01)
    assert results["h2"].achieved["h2"] >= optimum * (1 - 1e-6)


@pytest.mark.parametrize("payload_force", [False, True])
def test_unconstrained_hinf_lmi_agrees_with_riccati_gamma(airframe, model, payload_force):
    cfg = DesignConfig(
        hinf=Weights(position=1.0, integral=1.0, tilt=0.3, yaw=0.3, input=0.02),
        constraints=Constraints(apply_to=()),
        decay_rate_1_s=DecayRates(hinf=0.0),
    )
    if payload_force:
        # With w entering only with the inputs, gamma* is exactly the input weight (at low
        # frequency du = -w); a force on the payload makes the comparison a real one.
        force = np.zeros((19, 3))
        force[[1, 3, 5], range(3)] = 1.0 / airframe.total_mass_kg
        model = replace(model, Bw=np.hstack([model.Bw, force]))
    g_star = cert.hinf_riccati_gamma(*_riccati_data(model, cfg.hinf))
    if payload_force:
        assert g_star > 1.5 * cfg.hinf.input
    res = synthesize("hinf", airframe, cfg, gamma=1.05 * g_star, model=model)
    assert res.achieved["hinf"] <= 1.05 * g_star * (1 + 1e-6)
    assert res.achieved["hinf"] >= g_star * (1 - 1e-3)  # no gain beats the Riccati infimum
    with pytest.raises(InfeasibleDesignError, match="gamma"):
        synthesize("hinf", airframe, cfg, gamma=0.95 * g_star, model=model)
    assert cert.hinf_riccati_feasible(*_riccati_data(model, cfg.hinf), 1.05 * g_star)
    assert not cert.hinf_riccati_feasible(*_riccati_data(model, cfg.hinf), 0.95 * g_star)


def _lag_augmented(model, K, tau_s: float) -> np.ndarray:
    """e' = Abar e - Bu du_a, du_a' = (K e - du_a) / tau: the loop with a first-order lag of
    the rotor commands (docs/paper.md, 'Motor lag')."""
    n = K.shape[0]
    return np.block([[model.Abar, -model.Bu], [K / tau_s, -np.eye(n) / tau_s]])


@pytest.mark.parametrize("design", DESIGNS)
def test_a_fast_motor_lag_keeps_every_design_stable(results, model, design):
    acl = _lag_augmented(model, results[design].K, 0.005)
    assert cert.spectral_abscissa(acl) < -0.2


def test_a_30_ms_motor_lag_destabilizes_the_hinf_gain_only(results, model):
    """The cause test_paper's strict xfail names: the lag-augmented linear loop of the H-inf
    gain has an eigenvalue in the right half-plane at 30 ms; H2, mixed and LQR keep theirs
    left of -0.2 (docs/paper.md: hinf +1.56, h2 -0.28, mixed -0.52)."""
    abscissa = {d: cert.spectral_abscissa(_lag_augmented(model, results[d].K, 0.030))
                for d in DESIGNS}  # fmt: skip
    assert abscissa["hinf"] > 0.5, abscissa
    assert all(abscissa[d] < -0.2 for d in ("h2", "mixed", "lqr")), abscissa


def test_lqr_is_the_riccati_gain(results, model):
    out = weighted_output(DesignConfig().lqr)
    F, _ = cert.h2_riccati_optimum(model.Abar, model.Bw, -model.Bu, out.C, out.D)
    np.testing.assert_allclose(results["lqr"].K, F, rtol=1e-6, atol=1e-6)


# -- constraints ---------------------------------------------------------------------


@pytest.mark.parametrize("design", ("hinf", "mixed"))
def test_input_constraint_holds_over_the_whole_ellipsoid(results, design):
    res = results[design]
    cfg = DesignConfig()
    umax, alpha = cfg.constraints.input_max_rad_s, res.constraint_bounds["alpha"]
    X = res.X
    support = np.array([cert.ellipsoid_support(k, X, alpha) for k in res.K])
    assert np.all(support <= umax * (1 + 1e-6))
    np.testing.assert_allclose(support, res.constraint_bounds["inputs_rad_s"], rtol=1e-9)
    # Sampling the boundary: never above the support function, and its maximizer attains it.
    rng = np.random.default_rng(3)
    L = np.linalg.cholesky(X)
    dirs = rng.standard_normal((20000, 19))
    pts = np.sqrt(alpha) * (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)) @ L.T
    du = pts @ res.K.T
    assert np.all(np.abs(du) <= support * (1 + 1e-9))
    for i, k in enumerate(res.K):
        x_star = np.sqrt(alpha) * X @ k / np.sqrt(k @ X @ k)
        assert cert.ellipsoid_level(x_star, X) == pytest.approx(alpha, rel=1e-9)
        assert abs(k @ x_star) == pytest.approx(support[i], rel=1e-9)


@pytest.mark.parametrize("design", ("hinf", "mixed"))
def test_the_step_starts_inside_the_invariant_ellipsoid(results, model, design):
    res = results[design]
    e0 = np.asarray(DesignConfig().constraints.initial_error)
    alpha = res.constraint_bounds["alpha"]
    assert cert.ellipsoid_level(e0, res.X) <= alpha * (1 + 1e-6)
    acl = model.Abar - model.Bu @ res.K
    assert cert.lyapunov_decrease(acl, res.X) < 0
    # so the noise-free step never leaves it, and its inputs stay within the limit
    from scipy.linalg import expm

    phi = expm(acl * 0.05)
    e = e0.copy()
    for _ in range(400):
        e = phi @ e
        assert cert.ellipsoid_level(e, res.X) <= alpha * (1 + 1e-6)
        assert np.all(np.abs(res.K @ e) <= DesignConfig().constraints.input_max_rad_s)


def test_output_constraints_bound_the_tilt(results):
    for design in ("hinf", "mixed"):
        for name, bound in DesignConfig().constraints.outputs.items():
            assert results[design].constraint_bounds["outputs"][name] <= bound * (1 + 1e-6)


# -- Lemma 3 -------------------------------------------------------------------------


def test_mixed_design_lies_between_the_pure_designs(results, model):
    mixed = results["mixed"]
    _, h2_opt = cert.h2_riccati_optimum(*_riccati_data(model, DesignConfig().h2))
    assert mixed.achieved["hinf"] <= DesignConfig().mixed_gamma * (1 + 1e-6)
    assert mixed.achieved["h2"] >= h2_opt * (1 - 1e-6)
    assert mixed.achieved["h2"] >= results["h2"].achieved["h2"] * (1 - 1e-6)
    assert mixed.achieved["hinf"] < results["h2"].achieved["hinf"]


# -- bad input -----------------------------------------------------------------------


def test_gamma_too_small_names_the_lmi_and_the_bound(airframe):
    with pytest.raises(InfeasibleDesignError, match=r"gamma = 0\.02.*relax gamma") as info:
        synthesize("mixed", airframe, gamma=0.02)
    assert "H-infinity LMI" in str(info.value)


def test_constraints_too_tight_name_the_constraint_to_relax(airframe):
    cfg = DesignConfig(constraints=Constraints(input_max_rad_s=2.0))
    with pytest.raises(InfeasibleDesignError, match="constraint LMIs.*input_max_rad_s"):
        synthesize("hinf", airframe, cfg)


def test_h2_with_constraints_too_tight_names_the_constraints(airframe):
    cfg = DesignConfig(constraints=Constraints(input_max_rad_s=2.0, apply_to=("h2",)))
    with pytest.raises(InfeasibleDesignError, match="H2 LMI set.*constraint LMIs.*relax"):
        synthesize("h2", airframe, cfg)


def test_unknown_solver_and_design_are_refused(airframe):
    with pytest.raises(SynthesisError, match="unknown solver"):
        synthesize("h2", airframe, solver="MOSEK-NOT-HERE")
    with pytest.raises(SynthesisError, match="unknown design"):
        synthesize("h3", airframe)
    with pytest.raises(SynthesisError, match="gamma must be"):
        synthesize("mixed", airframe, gamma=float("nan"))


def test_weights_that_leave_a_mode_unobserved_are_refused(airframe):
    cfg = DesignConfig(h2=replace(DesignConfig().h2, integral=0.0, position=0.0))
    with pytest.raises(SynthesisError, match="unobserved.*integral"):
        synthesize("h2", airframe, cfg)
    cfg = DesignConfig(lqr=replace(DesignConfig().lqr, input=0.0))
    with pytest.raises(SynthesisError, match=r"\[lqr\] input"):
        synthesize("lqr", airframe, cfg)
    cfg = DesignConfig(constraints=Constraints(apply_to=()))
    with pytest.raises(SynthesisError, match=r"\[hinf\] input"):
        synthesize("hinf", airframe, cfg)


def test_errors_are_project_errors(airframe):
    with pytest.raises(QuadPayloadError):
        synthesize("h2", airframe, solver="CVXOPT")


# -- SCS ------------------------------------------------------------------------------


def test_scs_result_is_either_certified_or_refused(airframe, model):
    try:
        res = synthesize("h2", airframe, solver="SCS")
    except CertificateFailedError as exc:
        assert "SCS" in str(exc)
        return
    acl = model.Abar - model.Bu @ res.K
    assert cert.spectral_abscissa(acl) < 0
    assert res.achieved["h2"] <= res.bounds["h2"] * (1 + 1e-6)
    assert res.solver["name"] == "SCS"


def test_a_tampered_result_fails_its_certificate(results, airframe):
    res = results["mixed"]
    assert check_result(res, airframe).achieved["h2"] == pytest.approx(res.achieved["h2"])
    bad = replace(res, K=0.2 * res.K)  # still stabilizing? in any case not within the bounds
    with pytest.raises(CertificateFailedError):
        check_result(bad, airframe)
    with pytest.raises(CertificateFailedError, match="not Hurwitz"):
        check_result(replace(res, K=np.zeros((4, 19))), airframe)


def test_gains_for_another_airframe_are_refused(results, airframe):
    with pytest.raises(SynthesisError, match="another airframe"):
        check_result(replace(results["h2"], airframe_hash="0" * 64), airframe)


# -- gains file ----------------------------------------------------------------------


@pytest.mark.parametrize("design", DESIGNS)
def test_gains_file_round_trip(results, tmp_path, design):
    res = results[design]
    path = tmp_path / f"{design}.json"
    res.save(path)
    data = json.loads(path.read_text())
    for key in ("design", "K", "bounds", "achieved", "poles", "airframe_hash", "times_s"):
        assert key in data
    assert len(data["K"]) == 4 and all(len(row) == 19 for row in data["K"])
    back = DesignResult.load(path)
    np.testing.assert_array_equal(back.K, res.K)
    np.testing.assert_array_equal(back.poles, res.poles)
    np.testing.assert_array_equal(back.X, res.X)
    assert back.bounds == res.bounds and back.achieved == res.achieved
    assert back.airframe_hash == res.airframe_hash
    assert back.design_config() == DesignConfig()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(K=d["K"][:3]), "K must have shape 4x19"),
        (lambda d: d["K"][0].__setitem__(0, float("nan")), "K contains NaN"),
        (lambda d: d.update(design="pid"), "unknown design"),
        (lambda d: d.pop("airframe_hash"), "missing key"),
        (lambda d: d.update(bounds={"h2": 1.0}), "bounds must be"),
        (lambda d: d.update(X=[[1.0]]), "X must have shape"),
    ],
)
def test_malformed_gains_files_are_refused(results, tmp_path, change, message):
    data = json.loads(results["h2"].to_json())
    change(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(GainsFileError, match=message):
        DesignResult.load(path)


def test_a_gains_file_that_is_not_json_is_refused(tmp_path):
    path = tmp_path / "gains.json"
    path.write_text("{ not json")
    with pytest.raises(GainsFileError, match="not a JSON gains file"):
        DesignResult.load(path)
    with pytest.raises(GainsFileError, match="cannot read"):
        DesignResult.load(tmp_path / "missing.json")


# -- structure lever -----------------------------------------------------------------


def test_even_odd_split_is_exact_for_a_symmetric_specification(airframe):
    # A step in height only is its own 180-degree image, so the split loses nothing.
    e0 = (0.0, 0.0, 0.0, 0.0, 1.0) + (0.0,) * 14
    cfg = DesignConfig(constraints=Constraints(initial_error=e0))
    full = synthesize("hinf", airframe, cfg, decouple=False)
    split = synthesize("hinf", airframe, cfg, structure=True)
    assert split.solver["structure"] == "even/odd split"
    assert full.solver["structure"] == "full"
    assert split.bounds["hinf"] == pytest.approx(full.bounds["hinf"], rel=1e-4)
    assert split.achieved["hinf"] <= split.bounds["hinf"] * (1 + 1e-6)
    assert max(split.constraint_bounds["inputs_rad_s"]) <= 280.0 * (1 + 1e-6)


def test_split_is_skipped_for_an_asymmetric_airframe(airframe, model):
    B = model.Bu.copy()
    B[:, 0] *= 1.1  # front rotor 10 % stronger: no 180-degree symmetry
    lopsided = replace(model, Bu=B, Bw=B.copy())
    res = synthesize("h2", airframe, model=lopsided, structure=True)
    assert res.solver["structure"] == "full"
    _, optimum = cert.h2_riccati_optimum(*_riccati_data(lopsided, DesignConfig().h2))
    assert res.achieved["h2"] == pytest.approx(optimum, rel=0.01)


# -- formulation ---------------------------------------------------------------------


def test_one_cone_for_inputs_and_step_gives_the_two_cone_minimum(airframe, model):
    # The synthesis puts the input Schur complement and the step's level in one cone; the
    # textbook form has two cones ([[U, R], [R', X]] and [[alpha, e0'], [e0, X]]). Both must
    # give the same smallest gamma for the constrained H-infinity design.
    import cvxpy as cp

    cfg = DesignConfig()
    c = cfg.constraints
    sx, su = cfg.scaling.state_vector(), cfg.scaling.input_rad_s
    zi = weighted_output(cfg.hinf)
    A = model.Abar * sx[None, :] / sx[:, None]
    B1 = model.Bw / sx[:, None]
    B2 = -model.Bu * su / sx[:, None]
    Ci, Di = zi.C * sx[None, :], zi.D * su
    e0 = (np.asarray(c.initial_error) / sx).reshape(-1, 1)
    n, m, nz, eps = 19, 4, Ci.shape[0], cfg.margin
    X = cp.Variable((n, n), symmetric=True)
    R = cp.Variable((m, n))
    U = cp.Variable((m, m), symmetric=True)
    mu = cp.Variable(nonneg=True)
    AXR = A @ X + X @ A.T + B2 @ R + R.T @ B2.T
    CXR = Ci @ X + Di @ R
    d = cfg.decay_rate_1_s.hinf
    cons = [
        cp.bmat([[AXR + B1 @ B1.T, CXR.T], [CXR, -mu * np.eye(nz)]]) << -eps * np.eye(n + nz),
        AXR + 2 * d * X << -eps * np.eye(n),
        cp.bmat([[U, R], [R.T, X]]) >> eps * np.eye(n + m),
        cp.diag(U) <= (c.input_max_rad_s / su) ** 2 / c.alpha,
        cp.bmat([[np.array([[c.alpha]]), e0.T], [e0, X]]) >> 0,
    ]
    for name, bound in c.outputs.items():
        j = TRACKING_STATE_NAMES.index(name)
        cons.append(X[j, j] <= (bound / sx[j]) ** 2 / c.alpha)
    cp.Problem(cp.Minimize(mu), cons).solve(solver="CLARABEL")
    two_cones = float(np.sqrt(mu.value))
    one_cone = synthesize("hinf", airframe, cfg, model=model)
    assert one_cone.bounds["hinf"] == pytest.approx(two_cones, rel=1e-3)
    assert one_cone.constraint_bounds["initial_level"] <= c.alpha * (1 + 1e-6)


def test_decoupled_blocks_are_found_from_the_model(airframe, model):
    # The rotors' horizontal forces couple the x and y chains, so the plant has three
    # input-disjoint blocks: horizontal (14 states), height (3) and yaw (2).
    h2 = synthesize("h2", airframe, model=model)
    assert h2.solver["structure"] == "3 decoupled blocks"
    # With constraints the step excites horizontal and height, which stay one block.
    assert synthesize("hinf", airframe, model=model).solver["structure"] == "2 decoupled blocks"
    B = model.Bu.copy()
    B[N_YAW_RATE, 0] *= 1.1  # front rotor's yaw torque 10 % larger: yaw no longer decouples
    skewed = replace(model, Bu=B, Bw=B.copy())
    assert synthesize("h2", airframe, model=skewed).solver["structure"] == "full"


@pytest.mark.parametrize("design", ("h2", "hinf", "mixed"))
def test_decoupled_blocks_cost_at_most_1e_4_of_the_full_bound(airframe, model, design):
    full = synthesize(design, airframe, model=model, decouple=False)
    blocks = synthesize(design, airframe, model=model)
    assert full.solver["structure"] == "full" != blocks.solver["structure"]
    norm = "h2" if design in ("h2", "mixed") else "hinf"
    assert blocks.bounds[norm] >= full.bounds[norm] * (1 - 1e-6)  # a restriction
    assert blocks.bounds[norm] <= full.bounds[norm] * (1 + 1e-4)
    assert blocks.achieved[norm] <= blocks.bounds[norm] * (1 + 1e-6)


# -- command line --------------------------------------------------------------------


def test_synth_command_prints_the_table_and_writes_loadable_gains(tmp_path, capsys, airframe):
    from quadpayload.bridge.cli import main

    out = tmp_path / "gains.json"
    assert main(["synth", "--design", "h2", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "LMI bound" in text and "achieved" in text and "closed-loop poles" in text
    res = DesignResult.load(out)
    assert res.design == "h2" and res.airframe_hash == airframe.params_hash()
    assert f"{res.achieved['h2']:.6g}" in text


def test_synth_command_reports_an_infeasible_gamma_in_one_line(capsys):
    from quadpayload.bridge.cli import main

    assert main(["synth", "--design", "mixed", "--gamma", "0.02"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "relax gamma" in err[0]
