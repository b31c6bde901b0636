"""Specification of ``quadpayload campaign`` (bridge.campaign).

Runs here are short (1-2 s of flight) so the default tests stay fast; the gain is the mixed
design synthesized once for the module. Oracles: the paper's own step run for the nominal
sample, closed-form Wilson intervals, LHS stratification, and tables compared byte for byte
across schedulers and interruptions.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quadpayload.bridge import cli
from quadpayload.bridge.analysis.campaign import (
    CampaignError,
    Criteria,
    Definition,
    build_box,
    create,
    execute,
    report,
    run,
    sampling,
    session,
    space,
    store,
)
from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
from quadpayload.bridge.control.law import LawConfig, TrackingLaw
from quadpayload.bridge.control.reference import StepReference
from quadpayload.bridge.flight.mission import MissionSpec
from quadpayload.sim.plant import state as st
from quadpayload.sim.plant.model import Plant


@pytest.fixture(scope="module")
def gains(airframe):
    from quadpayload.bridge.control.synthesis import synthesize

    return synthesize("mixed", airframe)


@pytest.fixture(scope="module")
def gains_file(gains, tmp_path_factory):
    path = tmp_path_factory.mktemp("gains") / "mixed.json"
    gains.save(path)
    return path


def _definition(airframe, runs=6, seed=4, duration_s=1.5, vary=()):
    return Definition(
        label="mixed", runs=runs, seed=seed, sampler="lhs", box=build_box(airframe, vary),
        mission=MissionSpec(kind="step", step_at_s=0.0, duration_s=duration_s),
    )  # fmt: skip


# -- one run ------------------------------------------------------------------------------


def test_the_nominal_sample_flies_exactly_the_papers_step(airframe, gains):
    """No perturbation, no lag, no delay: the run is `quadpayload paper`'s mixed step."""
    nominal = {
        "payload_mass_kg": airframe.payload_mass_kg,
        "cable_length_m": airframe.cable_length_m,
    }
    mission = MissionSpec(kind="step", step_at_s=0.0, duration_s=20.0)
    setup = run.Setup(airframe, gains, mission, SimConfig())
    traj, _, x0 = run.simulate_run(setup, seed=7, params=nominal)
    plant = Plant.from_airframe(airframe)
    ref = StepReference(plant, target_m=(-1.0, 1.0, 1.0), start_m=(0.0, 0.0, 0.0), duration_s=20.0)
    paper = simulate(
        plant, TrackingLaw(gains.K, LawConfig(airframe.omega_max_rad_s)), ref, SimConfig()
    )
    np.testing.assert_array_equal(traj.x, paper.x)
    row = run.fly(setup, 0, 7, nominal)
    assert row["success"] and row["failure"] == ""
    assert row["final_error_m"] < 0.02 and row["longest_saturation_s"] == 0.0


def test_true_airframe_carries_the_parameters(airframe):
    p = {"payload_mass_kg": 0.07, "cable_length_m": 0.6, "inertia_error": 0.1,
         "thrust_coef_error": -0.05, "moment_coef_error": 0.2}  # fmt: skip
    nominal_mass = airframe.payload_mass_kg
    af = run.true_airframe(airframe, p)
    assert af.payload_mass_kg == 0.07 and af.cable_length_m == 0.6
    np.testing.assert_allclose(af.inertia_kg_m2, np.array(airframe.inertia_kg_m2) * 1.1)
    np.testing.assert_allclose(af.kf, airframe.kf * 0.95)
    for r, r0 in zip(af.rotors, airframe.rotors, strict=True):
        assert r.moment_ratio_m == pytest.approx(r0.moment_ratio_m * 1.2)
    # The nominal airframe is untouched (frozen, and the controller is designed on it).
    assert airframe.payload_mass_kg == nominal_mass


def test_initial_state_has_the_sampled_swing_and_offset(plant):
    from quadpayload.bridge.analysis.metrics import cable_angle

    x_start = StepReference(plant).initial_state
    x0 = run.initial_state(x_start, {"initial_swing_rad": 0.15, "position_offset_m": 0.2}, seed=3)
    pos = list(st.PAYLOAD_POSITION)
    assert np.linalg.norm(x0[pos] - x_start[pos]) == pytest.approx(0.2)
    assert cable_angle(x0[None])[0] == pytest.approx(0.15, rel=0.01)
    same = run.initial_state(x_start, {"initial_swing_rad": 0.15, "position_offset_m": 0.2}, 3)
    other = run.initial_state(x_start, {"initial_swing_rad": 0.15, "position_offset_m": 0.2}, 4)
    np.testing.assert_array_equal(x0, same)
    assert not np.array_equal(x0, other)


def test_a_run_beyond_the_envelope_stops_there_and_fails(airframe, gains):
    """60 ms of rotor lag and 20 ms of delay make the nominal mixed gain diverge; the run
    ends at the first sample beyond the tilt limit, as a flight hands back there."""
    setup = run.Setup(airframe, gains, MissionSpec(kind="step", step_at_s=0.0, duration_s=20.0),
                      SimConfig(), Criteria(max_tilt_rad=0.5))  # fmt: skip
    row, traj = run.fly_traced(setup, 0, 1, {"motor_tau_s": 0.06, "loop_delay_s": 0.02})
    assert not row["success"] and row["failure"] in ("tilt", "error")
    assert traj.t_s[-1] < 20.0
    tilt = np.arccos(np.cos(traj.x[:, st.PHI]) * np.cos(traj.x[:, st.THETA]))
    if row["failure"] == "tilt":
        assert tilt[-1] > 0.5 and np.all(tilt[:-1] <= 0.5)


def test_a_windy_run_feels_the_wind_and_replays_exactly(airframe, gains):
    setup = run.Setup(airframe, gains, MissionSpec(kind="step", step_at_s=0.0, duration_s=3.0),
                      SimConfig())  # fmt: skip
    windy = {"wind_mean_m_s": 5.0, "gust_intensity_m_s": 7.7, "payload_drag_m2": 0.005}
    calm = {**windy, "wind_mean_m_s": 0.0, "gust_intensity_m_s": 0.0}
    a, ta = run.fly_traced(setup, 0, 5, windy)
    b, _ = run.fly_traced(setup, 0, 5, windy)
    c, tc = run.fly_traced(setup, 0, 5, calm)
    assert a == b
    assert not np.array_equal(ta.x, tc.x)
    assert run.wind(calm, 5) == {}
    mean = run.wind(windy, 5)["wind_mean_m_s"]
    assert math.hypot(mean[0], mean[1]) == pytest.approx(5.0) and mean[2] == 0.0


# -- the box and the plan ------------------------------------------------------------------


def test_default_box_scales_with_the_nominal_airframe(airframe):
    box = dict((n, (lo, hi)) for n, lo, hi in build_box(airframe).ranges)
    assert box["payload_mass_kg"] == pytest.approx((0.025, 0.075))
    assert box["cable_length_m"] == pytest.approx((0.35, 0.65))
    assert set(box) == {p.name for p in space.PARAMETERS}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("payload_mas_kg=0.01:0.1", "did you mean payload_mass_kg"),
        ("motor_tau_s=0.03:0.03", "empty"),
        ("motor_tau_s=0.05:0.01", "inverted"),
        ("payload_mass_kg=-1:0.1", "physical bounds"),
        ("motor_tau_s=a:b", "numbers"),
        ("motor_tau_s", "NAME=LO:HI"),
        ("sensor_noise_scale=2:1", "inverted"),
    ],
)
def test_bad_vary_is_refused_with_the_reason(airframe, text, message):
    with pytest.raises(CampaignError, match=message):
        build_box(airframe, [text])


def test_vary_overrides_and_holds(airframe):
    box = build_box(airframe, ["motor_tau_s=0.02:0.04", "loop_delay_s=0.005"])
    r = {n: (lo, hi) for n, lo, hi in box.ranges}
    assert r["motor_tau_s"] == (0.02, 0.04) and r["loop_delay_s"] == (0.005, 0.005)
    rows = sampling.plan(box, 7, 1, "sobol")
    assert all(p["loop_delay_s"] == 0.005 for _, _, p in rows)
    assert all(0.02 <= p["motor_tau_s"] < 0.04 for _, _, p in rows)


def test_lhs_puts_one_run_in_every_stratum_of_every_parameter(airframe):
    box = build_box(airframe)
    n = 16
    rows = sampling.plan(box, n, 11, "lhs")
    varied = [(name, lo, hi) for name, lo, hi in box.ranges if hi > lo]
    assert len(varied) == 11
    for name, lo, hi in varied:
        strata = sorted(int((p[name] - lo) / (hi - lo) * n) for _, _, p in rows)
        assert strata == list(range(n)), name


def test_plan_is_reproducible_and_run_seeds_do_not_depend_on_the_size(airframe):
    box = build_box(airframe)
    for sampler in sampling.SAMPLERS:
        assert sampling.plan(box, 9, 5, sampler) == sampling.plan(box, 9, 5, sampler)
    seeds_small = [s for _, s, _ in sampling.plan(box, 4, 5, "lhs")]
    seeds_big = [s for _, s, _ in sampling.plan(box, 12, 5, "lhs")]
    assert seeds_big[:4] == seeds_small
    assert len(set(seeds_big)) == 12
    assert sampling.plan(box, 4, 6, "random") != sampling.plan(box, 4, 5, "random")


# -- statistics -----------------------------------------------------------------------------


@pytest.mark.parametrize(("k", "n"), [(0, 10), (7, 10), (10, 10), (480, 1000)])
def test_success_ci_is_the_wilson_interval(k, n):
    z = 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo, hi = report.success_ci(k, n)
    assert lo == pytest.approx(max(0.0, centre - half), abs=1e-12)
    assert hi == pytest.approx(min(1.0, centre + half), abs=1e-12)


def test_bins_partition_the_runs_and_find_the_failing_end():
    rows = [{"x": v, "success": v < 0.6} for v in np.linspace(0.0, 1.0, 50)]
    b = report.bins(rows, "x", 0.0, 1.0, 5)
    assert sum(x["runs"] for x in b) == 50
    assert [x["success_rate"] for x in b][:3] == [1.0, 1.0, 1.0]
    assert b[-1]["success_rate"] == 0.0
    assert report.influence(b) == 1.0


# -- campaigns on disk ----------------------------------------------------------------------


def _table(path):
    return (path / store.RUNS).read_text()


def test_same_table_on_one_and_two_workers(tmp_path, airframe, gains):
    d = _definition(airframe)
    for name in ("w1", "w2"):
        create(tmp_path / name, d, airframe, gains)
    r1 = execute(tmp_path / "w1", "local", 1, write_report=False)
    r2 = execute(tmp_path / "w2", "local", 2, write_report=False)
    assert r1.done == r2.done == 6
    assert _table(tmp_path / "w1") == _table(tmp_path / "w2")
    camp = session.Campaign.open(tmp_path / "w1")
    assert [r["run_id"] for r in camp.rows()] == list(range(6))
    assert camp.setup().state_source == "estimate"  # the sensors and the estimator flew


@pytest.mark.slow  # a LocalCluster's worker processes take ~20 s to start on this machine
def test_same_table_on_a_dask_local_cluster(tmp_path, airframe, gains):
    pytest.importorskip("distributed")
    d = _definition(airframe)
    for name in ("w1", "dask"):
        create(tmp_path / name, d, airframe, gains)
    execute(tmp_path / "w1", "local", 1, write_report=False)
    execute(tmp_path / "dask", "dask", 2, write_report=False)
    assert _table(tmp_path / "w1") == _table(tmp_path / "dask")


@pytest.mark.slow  # starts its own LocalCluster, ~20 s
def test_same_table_on_an_existing_dask_cluster_by_address(tmp_path, airframe, gains):
    distributed = pytest.importorskip("distributed")
    d = _definition(airframe)
    for name in ("w1", "addr"):
        create(tmp_path / name, d, airframe, gains)
    execute(tmp_path / "w1", "local", 1, write_report=False)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        execute(tmp_path / "addr", cluster.scheduler_address, 2, write_report=False)
    assert _table(tmp_path / "w1") == _table(tmp_path / "addr")
    assert store.read_definition(tmp_path / "addr")["sessions"][-1]["scheduler"].startswith(
        "dask@tcp://"
    )


def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, airframe, gains):
    d = _definition(airframe, runs=8)
    for name in ("whole", "cut"):
        create(tmp_path / name, d, airframe, gains)
    execute(tmp_path / "whole", "local", 1, write_report=False)

    def ctrl_c_after_three(done, total):
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        execute(tmp_path / "cut", "local", 2, ctrl_c_after_three)
    kept = session.Campaign.open(tmp_path / "cut").rows()
    assert len(kept) == 3
    summary = store.read_definition(tmp_path / "cut")["sessions"][-1]
    assert summary["interrupted"] and summary["runs"] == 3
    # A hard kill may also cut the last line short: it is dropped and that run flown again.
    path = tmp_path / "cut" / store.RUNS
    text = path.read_text()
    path.write_text(text[: len(text) - 25])
    assert len(session.Campaign.open(tmp_path / "cut").rows()) == 2
    res = execute(tmp_path / "cut", "local", 2, write_report=False)
    assert res.ran == 6 and res.done == 8
    assert _table(tmp_path / "cut") == _table(tmp_path / "whole")


def test_report_summary_replay_and_compare(tmp_path, airframe, gains, capsys):
    d = _definition(airframe, runs=10, duration_s=2.0)
    create(tmp_path / "a", d, airframe, gains)
    res = execute(tmp_path / "a", "local", 1)
    s = res.summary
    rows = session.Campaign.open(tmp_path / "a").rows()
    assert s["runs"] == 10 and s["succeeded"] == sum(r["success"] for r in rows)
    assert s["success_ci"] == pytest.approx(list(report.success_ci(s["succeeded"], 10)))
    for key in ("wall_s", "scheduler", "workers", "success_rate"):
        assert key in s
    text = (tmp_path / "a" / "report.md").read_text()
    assert "95 % Wilson interval" in text and f"--replay {tmp_path / 'a'}" in text
    for fig in ("success_vs_parameters.png", "outcomes.png", "scatter.png"):
        assert (tmp_path / "a" / fig).stat().st_size > 1000

    worst = report.worst_runs(rows, 1)[0]["run_id"]
    assert cli.main(["campaign", "--replay", str(tmp_path / "a"), str(worst)]) == 0
    assert "matches runs.csv" in capsys.readouterr().out
    traj = (tmp_path / "a" / "replay" / f"run_{worst}" / "trajectory.csv").read_text().splitlines()
    assert traj[0].startswith("t_s,xP,dxP") and len(traj) > 2

    create(tmp_path / "b", d, airframe, dataclasses.replace(gains, K=gains.K * 0.8))
    execute(tmp_path / "b", "local", 1, write_report=False)
    cmp, md = session.compare(tmp_path / "a", tmp_path / "b")
    assert cmp["runs"] == 10
    assert cmp["both_succeed"] + cmp["only_a"] == cmp["a"]["succeeded"]
    assert cmp["both_succeed"] + cmp["only_b"] == cmp["b"]["succeeded"]
    assert "McNemar" in md
    create(tmp_path / "c", _definition(airframe, runs=10, seed=99), airframe, gains)
    with pytest.raises(CampaignError, match="do not share their samples"):
        session.compare(tmp_path / "a", tmp_path / "c")


# -- the command line ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "extra",
    [
        ["--vary", "payload_mas_kg=0.01:0.1"],
        ["--vary", "motor_tau_s=0.03:0.03"],
        ["--vary", "motor_tau_s=0.05:0.01"],
        ["--workers", "0"],
        ["--scheduler", "nowhere"],
    ],
)
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, gains_file, capsys, extra):
    out = tmp_path / "c"
    argv = ["campaign", "--design", str(gains_file), "--runs", "3", "--out", str(out), *extra]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadpayload campaign: error: ") and err.count("\n") == 1
    assert not out.exists()


def test_a_design_that_does_not_synthesize_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("mixed_gamma = 0.0001\n")
    out = tmp_path / "c"
    argv = ["campaign", "--design", "mixed", "--config", str(bad), "--runs", "3", "--out", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "infeasible" in err and err.count("\n") == 1
    assert not out.exists()


def test_cli_runs_and_resumes_a_campaign(tmp_path, gains_file, capsys):
    out = tmp_path / "c"
    argv = ["campaign", "--design", str(gains_file), "--runs", "4", "--seed", "2", "--out",
            str(out), "--duration", "1", "--workers", "1"]  # fmt: skip
    assert cli.main(argv) == 0
    line = capsys.readouterr().out
    assert "of 4 runs succeeded" in line
    assert cli.main(argv) == 2  # the directory already holds a campaign
    assert "--resume" in capsys.readouterr().err
    assert cli.main(["campaign", "--resume", str(out), "--workers", "1"]) == 0
    assert len((out / store.RUNS).read_text().splitlines()) == 5


@pytest.mark.slow  # a real Ctrl-C to a real pool, a resume and a reference run: ~60 s here
def test_ctrl_c_keeps_the_finished_runs_and_resume_finishes_them(tmp_path, gains_file):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "c"
    argv = [sys.executable, "-m", "quadpayload.bridge.cli", "campaign", "--design",
            str(gains_file), "--runs", "300", "--seed", "8", "--out", str(out), "--duration",
            "4", "--workers", "2"]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    runs = out / store.RUNS
    while time.monotonic() < deadline and proc.poll() is None:
        if runs.exists() and len(runs.read_text().splitlines()) > 3:
            break
        time.sleep(0.02)
    # 300 runs of 4 s are ~4 CPU-s of work: the signal lands well before the end.
    assert proc.poll() is None, "the campaign ended before it could be interrupted"
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert f"--resume {out}" in err
    kept = session.Campaign.open(out).rows()
    assert 3 <= len(kept) < 300
    assert cli.main(["campaign", "--resume", str(out), "--workers", "2"]) == 0

    whole = tmp_path / "whole"
    assert cli.main([*argv[3:11], str(whole), *argv[12:]]) == 0
    assert _table(out) == _table(whole)


def test_gains_for_another_airframe_are_refused(tmp_path, gains_file, capsys):
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH

    heavier = tmp_path / "heavier.params"
    text = DEFAULT_PARAMS_PATH.read_text()
    assert "QP_MASS_PAY\t0.05\t" in text
    heavier.write_text(text.replace("QP_MASS_PAY\t0.05\t", "QP_MASS_PAY\t0.08\t"))
    out = tmp_path / "c"
    argv = ["campaign", "--design", str(gains_file), "--params", str(heavier), "--runs", "2",
            "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 2
    assert "another airframe" in capsys.readouterr().err
    assert not out.exists()


def test_list_parameters_names_every_parameter_and_the_pending_ones(capsys):
    assert cli.main(["campaign", "--list-parameters"]) == 0
    text = capsys.readouterr().out
    for p in space.PARAMETERS:
        assert p.name in text
    for name in space.PENDING:
        assert f"{name}" in text and "not yet" in text


def test_parquet_beside_the_csv_holds_the_same_table(tmp_path, airframe, gains):
    pq = pytest.importorskip("pyarrow.parquet")
    create(tmp_path / "c", _definition(airframe, runs=3, duration_s=1.0), airframe, gains)
    execute(tmp_path / "c", "local", 1, write_report=False)
    table = pq.read_table(tmp_path / "c" / store.PARQUET).to_pylist()
    rows = session.Campaign.open(tmp_path / "c").rows()
    assert len(table) == len(rows) == 3
    for got, want in zip(table, rows, strict=True):
        assert set(got) == set(want)
        for k, v in want.items():
            if isinstance(v, float) and math.isnan(v):
                assert math.isnan(got[k])
            else:
                assert got[k] == v, k


def test_the_robust_design_flies_through_its_augmented_law_where_mixed_fails(airframe, gains):
    """50 ms of rotor lag and 12 ms of delay: the nominal mixed gain leaves the envelope, the
    robust mixed design (its shipped certified gains, flown with its rotor observer as fly
    flies it) settles."""
    from quadpayload.bridge.control.augmented_law import AugmentedLaw
    from quadpayload.bridge.control.flight_designs import synthesize_named
    from quadpayload.bridge.control.law import LawConfig

    mission = MissionSpec(kind="step", step_at_s=0.0, duration_s=20.0)
    hard = {"motor_tau_s": 0.05, "loop_delay_s": 0.012}
    robust = run.Setup(airframe, synthesize_named("robust-mixed", airframe), mission, SimConfig())
    assert isinstance(run.make_law(robust, LawConfig(airframe.omega_max_rad_s)), AugmentedLaw)
    row = run.fly(robust, 0, 1, hard)
    assert row["success"], row
    assert not run.fly(run.Setup(airframe, gains, mission, SimConfig()), 0, 1, hard)["success"]


def test_the_state_source_defaults_to_the_estimate_and_an_unknown_one_is_refused(airframe):
    assert _definition(airframe).state_source == "estimate"
    with pytest.raises(CampaignError, match="unknown --state-source 'guess'"):
        dataclasses.replace(_definition(airframe), state_source="guess")
