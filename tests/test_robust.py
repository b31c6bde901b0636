"""The robust mixed flight design: certificates, the goals of issue 16, the gains file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import quadpayload.bridge.control as control
from quadpayload.bridge.analysis import metrics
from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
from quadpayload.bridge.control.augmented_law import AugmentedLaw
from quadpayload.bridge.control.design import (
    Augmentation,
    DesignConfig,
    DesignConfigError,
    Requirements,
    RobustBox,
    Weights,
    config_from_dict,
    load_design_config,
)
from quadpayload.bridge.control.errors import CertificateFailedError, GainsFileError, SynthesisError
from quadpayload.bridge.control.law import LawConfig
from quadpayload.bridge.control.prefilter import Prefilter, PrefilteredLaw
from quadpayload.bridge.control.reference import StepReference
from quadpayload.bridge.control.robust import (
    AugmentedResult,
    certify_margins,
    load_gains,
    synthesize_augmented,
)
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe
from quadpayload.sim.plant.model import Plant, linearize
from quadpayload.sim.plant.state import N_STATES, PAYLOAD_POSITION

DESIGNS = Path(control.__file__).with_name("designs")
SHIPPED = DESIGNS / "robust-mixed.json"
AIRFRAME = Airframe.from_file(DEFAULT_PARAMS_PATH)
GOALS = Requirements(
    min_rotor_lag_s=0.06, min_delay_s=0.04, min_disk_gain_db=6.0, min_disk_phase_deg=35.0
)


@pytest.fixture(scope="module")
def shipped() -> AugmentedResult:
    return AugmentedResult.load(SHIPPED)


def test_shipped_gains_are_the_robust_toml_design_for_the_shipped_airframe(shipped):
    cfg = load_design_config(DESIGNS / "robust.toml")
    assert shipped.airframe_hash == AIRFRAME.params_hash()
    assert shipped.design == "mixed"
    assert shipped.augmentation == cfg.model
    assert shipped.robust["box"] == cfg.robust.to_dict()
    assert len(shipped.robust["vertices"]) == 8
    assert shipped.K.shape == (4, 27)
    assert shipped.model["state_order"][19:] == [f"ew{i}" for i in range(1, 5)] + [
        f"xi{i}" for i in range(1, 5)
    ]
    # every vertex's achieved norms lie within the common bounds
    for v in shipped.robust["vertices"]:
        assert v["achieved"]["hinf"] <= shipped.bounds["hinf"] * (1 + 1e-6)
        assert v["achieved"]["h2"] <= shipped.bounds["h2"] * (1 + 1e-6)


def _loop(A, B, K, *, tau, tau_law, h, h_law, observer):
    """The closed loop built here, independently of bridge.control.margins.

    States: e (16), integrals i (3), true rotor errors w = u_d - omega (4), the plant's
    delay as a first-order Pade state p (4), the law's delay state xi (4) and, with the
    observer, its rotor estimate (4). du = K [e; i; w_used; xi].
    """
    n_e, n = N_STATES, N_STATES + 3 + 4 + 4 + 4 + (4 if observer else 0)
    E, I, W, P, XI = 0, n_e, n_e + 3, n_e + 7, n_e + 11
    WH = n_e + 15
    G = np.zeros((4, n))  # du = G x
    G[:, E : E + n_e] = K[:, :n_e]
    G[:, I : I + 3] = K[:, n_e:19]
    G[:, (WH if observer else W) : (WH if observer else W) + 4] = K[:, 19:23]
    G[:, XI : XI + 4] = K[:, 23:27]
    M = np.zeros((n, n))
    M[E : E + n_e, E : E + n_e] = A
    M[E : E + n_e, W : W + 4] = B
    for k, j in enumerate(PAYLOAD_POSITION):
        M[I + k, E + j] = 1.0
    eye = np.eye(4)
    # plant delay: p' = (2/h)(du - p); du_h = 2 p - du; rotors: w' = -(w + du_h) / tau
    M[P : P + 4] = (2 / h) * G
    M[P : P + 4, P : P + 4] -= (2 / h) * eye
    M[W : W + 4, W : W + 4] -= eye / tau
    M[W : W + 4, P : P + 4] -= 2 * eye / tau
    M[W : W + 4] += G / tau
    # the law's copy: xi' = (2/h_law)(du - xi); observer w_hat' = -(w_hat + 2 xi - du) / tau_law
    M[XI : XI + 4] += (2 / h_law) * G
    M[XI : XI + 4, XI : XI + 4] -= (2 / h_law) * eye
    if observer:
        M[WH : WH + 4, WH : WH + 4] -= eye / tau_law
        M[WH : WH + 4, XI : XI + 4] -= 2 * eye / tau_law
        M[WH : WH + 4] += G / tau_law
    return M


def test_stable_at_every_vertex_and_on_a_5x5x5_grid(shipped):
    aug = shipped.augmentation
    box = RobustBox(**shipped.robust["box"])
    points = box.vertices() + box.grid(5)
    assert len(points) == 8 + 125
    worst = -np.inf
    for v in points:
        lin = linearize(Plant.from_airframe(v.airframe(AIRFRAME)))
        for observer in (True, False):
            M = _loop(
                lin.A,
                lin.B,
                shipped.K,
                tau=v.rotor_lag_s,
                tau_law=aug.rotor_lag_s,
                h=aug.model_delay_s,
                h_law=aug.model_delay_s,
                observer=observer,
            )
            worst = max(worst, np.linalg.eigvals(M).real.max())
    assert worst < -0.1  # the slowest mode decays faster than e^(-0.1 t) everywhere


def test_the_independent_loop_agrees_with_the_margin_code(shipped):
    # the margins module's loop (6th-order Pade) and this file's (1st-order) agree on the
    # nominal plant's slow poles
    from quadpayload.bridge.control import margins as mg

    aug = shipped.augmentation
    lin = linearize(Plant.from_airframe(AIRFRAME))
    mine = _loop(
        lin.A,
        lin.B,
        shipped.K,
        tau=aug.rotor_lag_s,
        tau_law=aug.rotor_lag_s,
        h=aug.model_delay_s,
        h_law=aug.model_delay_s,
        observer=True,
    )
    theirs = mg.closed_loop_matrix(
        lin.A,
        lin.B,
        shipped.K,
        aug,
        rotor_lag_s=aug.rotor_lag_s,
        delay_s=aug.model_delay_s,
        pade_order=1,
    )
    assert np.sort_complex(np.linalg.eigvals(mine)) == pytest.approx(
        np.sort_complex(np.linalg.eigvals(theirs)), rel=1e-6, abs=1e-6
    )


def test_margins_meet_the_goals_and_match_the_gains_file(shipped):
    m = certify_margins(
        shipped.K, shipped.augmentation, AIRFRAME, RobustBox(**shipped.robust["box"]), GOALS
    )
    assert m["rotor_lag_s"] >= 0.06
    assert m["delay_s"] >= 0.04
    assert m["disk_gain_db"] >= 6.0 and m["disk_phase_deg"] >= 35.0
    for d in m["disk_loop_at_a_time"]:
        assert d["gain_db"] >= 6.0 and d["phase_deg"] >= 35.0
    for key in ("rotor_lag_s", "delay_s", "disk_gain_db", "disk_phase_deg"):
        assert shipped.margins[key] == pytest.approx(m[key], rel=1e-6)
    # independent spot checks of the two tolerances with this file's loop
    aug = shipped.augmentation
    lin = linearize(Plant.from_airframe(AIRFRAME))
    for tau, h in ((0.06, aug.model_delay_s), (aug.rotor_lag_s, 0.04 + aug.hold_delay_s)):
        M = _loop(
            lin.A,
            lin.B,
            shipped.K,
            tau=tau,
            tau_law=aug.rotor_lag_s,
            h=h,
            h_law=aug.model_delay_s,
            observer=True,
        )
        assert np.linalg.eigvals(M).real.max() < 0


def test_a_requirement_the_gain_misses_is_refused_with_one_line(shipped):
    with pytest.raises(CertificateFailedError) as exc:
        certify_margins(
            shipped.K, shipped.augmentation, AIRFRAME, None, Requirements(min_delay_s=0.2)
        )
    msg = str(exc.value)
    assert "tolerated delay" in msg and "\n" not in msg


def test_the_paper_mixed_gain_misses_the_goals():
    # The nominal design has no margin for the rotor lag and delay of a real airframe
    # (docs/synthesis.md, table nominal vs robust): the certificate says which.
    from quadpayload.bridge.control.synthesis import synthesize

    res = synthesize("mixed", AIRFRAME)
    aug = Augmentation(rotor_lag_s=0.03, delay_s=0.004, control_rate_hz=250)
    # the paper's law has no rotor states: certify the 19-state gain on a lagging plant
    with pytest.raises(CertificateFailedError, match="tolerated delay"):
        certify_margins(np.hstack([res.K, np.zeros((4, 8))]), aug, AIRFRAME, None, GOALS)


def _step(K, aug, *, prefilter: bool):
    plant = Plant.from_airframe(AIRFRAME)
    law = AugmentedLaw(K, aug, LawConfig(omega_max_rad_s=AIRFRAME.omega_max_rad_s))
    if prefilter:
        law = PrefilteredLaw(law, Prefilter.for_airframe(AIRFRAME))
    ref = StepReference(plant)
    cfg = SimConfig(duration_s=12.0, motor_lag_s=0.03, loop_delay_s=0.004)
    traj = simulate(plant, law, ref, cfg)
    start, target = np.zeros(3), np.array(ref.target_m)
    p = traj.position_m
    progress = metrics.step_progress(p, start, target)
    err = np.linalg.norm(p - target, axis=1)
    return (
        metrics.overshoot(progress),
        metrics.settling_time(traj.t_s, err, 0.05 * np.linalg.norm(target)),
        err[-1],
    )


def test_prefiltered_step_on_the_lagging_delayed_plant_meets_the_goal(shipped):
    # nonlinear plant, 30 ms rotor lag, 4 ms loop delay, the law at 250 Hz with its observer
    over, settle, final = _step(shipped.K, shipped.augmentation, prefilter=True)
    assert over <= 0.15
    assert settle <= 5.0
    assert final < 0.01


@pytest.mark.slow
def test_without_the_prefilter_the_same_step_overshoots():
    shipped = AugmentedResult.load(SHIPPED)
    over, settle, _ = _step(shipped.K, shipped.augmentation, prefilter=False)
    assert over > 0.3


def _round_trip(res, tmp_path):
    path = tmp_path / "gains.json"
    res.save(path)
    back = load_gains(path)
    assert isinstance(back, AugmentedResult)
    assert np.array_equal(back.K, res.K) and back.margins == json.loads(res.to_json())["margins"]


def test_augmented_h2_design_certifies_and_round_trips(tmp_path):
    aug = Augmentation(rotor_lag_s=0.03, delay_s=0.004, control_rate_hz=250.0)
    res = synthesize_augmented("h2", AIRFRAME, DesignConfig(), aug)
    assert res.K.shape == (4, 27) and res.robust is None
    assert res.achieved["h2"] <= res.bounds["h2"] * (1 + 1e-6)
    assert res.margins["rotor_lag_s"] > 0.03
    _round_trip(res, tmp_path)


@pytest.mark.slow
def test_augmented_mixed_design_certifies_and_round_trips(tmp_path):
    cfg = config_from_dict({"hinf": {"position": 1.0, "integral": 0.3}})
    aug = Augmentation(rotor_lag_s=0.03, delay_s=0.004, control_rate_hz=250.0)
    res = synthesize_augmented("mixed", AIRFRAME, cfg, aug)
    assert res.K.shape == (4, 27) and res.robust is None
    assert res.achieved["hinf"] <= res.bounds["hinf"] * (1 + 1e-6)
    assert res.margins["delay_s"] > 0.04  # 42.6 ms measured
    _round_trip(res, tmp_path)


def test_augmented_lqr_and_its_limits():
    aug = Augmentation(rotor_lag_s=0.03, delay_s=0.004, control_rate_hz=250.0)
    res = synthesize_augmented("lqr", AIRFRAME, DesignConfig(), aug)
    assert res.achieved["spectral_abscissa"] < 0
    assert res.margins["rotor_lag_s"] > 0.03
    with pytest.raises(SynthesisError, match="no robust form"):
        synthesize_augmented("lqr", AIRFRAME, DesignConfig(), aug, RobustBox())


def test_robust_config_is_validated():
    with pytest.raises(DesignConfigError, match="low <= high"):
        config_from_dict({"robust": {"payload_mass_scale": [1.5, 0.5]}})
    with pytest.raises(DesignConfigError, match="unknown key"):
        config_from_dict({"robust": {"mass": [1, 2]}})
    with pytest.raises(DesignConfigError, match="grid_points"):
        config_from_dict({"certify": {"grid_points": 1}})
    cfg = load_design_config(DESIGNS / "robust.toml")
    assert config_from_dict(cfg.to_dict()) == cfg
    # the paper's configuration does not grow new keys
    assert set(DesignConfig().to_dict()) == set(
        config_from_dict(DesignConfig().to_dict()).to_dict()
    )
    assert "robust" not in DesignConfig().to_dict()
    assert cfg.hinf == Weights(position=1.0, integral=0.3)


def test_broken_augmented_gains_files_are_refused(tmp_path, shipped):
    data = json.loads(shipped.to_json())
    data["K"] = data["K"][:3]
    with pytest.raises(GainsFileError, match="K must have shape"):
        AugmentedResult.from_json(json.dumps(data))
    data = json.loads(shipped.to_json())
    data["model"]["state_order"] = data["model"]["state_order"][:19]
    with pytest.raises(GainsFileError, match="state_order"):
        AugmentedResult.from_json(json.dumps(data))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(GainsFileError):
        load_gains(bad)


@pytest.mark.slow
def test_robust_synthesis_reproduces_the_shipped_gains(shipped):
    res = synthesize_augmented("mixed", AIRFRAME, load_design_config(DESIGNS / "robust.toml"))
    assert res.bounds["h2"] == pytest.approx(shipped.bounds["h2"], rel=1e-3)
    assert res.margins["delay_s"] >= 0.04
