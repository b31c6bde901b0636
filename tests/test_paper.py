"""Specification of the paper's Section 4 as reproduced by ``quadpayload paper``.

The metric functions are checked against responses whose figures are known in closed form;
the experiment is run once (three syntheses, three 20 s step runs, the star) and the paper's
qualitative claims are asserted from its metrics.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from quadpayload.bridge.analysis import metrics as M
from quadpayload.firmware_params import ModelError

# -- metric functions on responses with known figures -------------------------------------


class TestStepFigures:
    tau = 0.7

    def first_order(self):
        t = np.linspace(0.0, 10.0, 100001)
        return t, 1.0 - np.exp(-t / self.tau)

    def test_rise_time_of_first_order_response_is_tau_ln9(self):
        t, y = self.first_order()
        assert M.rise_time(t, y) == pytest.approx(self.tau * math.log(9.0), abs=2e-4)

    def test_settling_time_of_first_order_response_is_tau_ln20(self):
        t, y = self.first_order()
        assert M.settling_time(t, np.abs(1.0 - y), 0.05) == pytest.approx(
            self.tau * math.log(20.0), abs=2e-4
        )

    def test_overshoot_of_second_order_response(self):
        zeta, wn = 0.3, 2.0
        t = np.linspace(0.0, 20.0, 200001)
        wd = wn * math.sqrt(1 - zeta**2)
        y = 1 - np.exp(-zeta * wn * t) * (
            np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)
        )
        expected = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
        assert M.overshoot(y) == pytest.approx(expected, rel=1e-6)

    def test_undefined_figures_are_nan_not_made_up(self):
        t = np.linspace(0.0, 1.0, 11)
        assert math.isnan(M.rise_time(t, 0.5 * t))
        assert math.isnan(M.settling_time(t, np.ones_like(t), 0.05))

    def test_progress_projects_on_the_step_direction(self):
        p = np.array([[0.0, 0.0, 0.0], [-0.5, 0.5, 0.5], [-1.0, 1.0, 1.0], [-1.0, 1.0, 2.0]])
        np.testing.assert_allclose(
            M.step_progress(p, np.zeros(3), np.array([-1.0, 1.0, 1.0])), [0, 0.5, 1, 4 / 3]
        )

    def test_rms_of_a_sine_is_amplitude_over_sqrt2(self):
        t = np.linspace(0.0, 2 * math.pi, 10001)
        assert M.rms(t, 3 * np.sin(t)) == pytest.approx(3 / math.sqrt(2), rel=1e-6)

    def test_mismatched_lengths_are_refused(self):
        with pytest.raises(M.MetricsError):
            M.rise_time(np.arange(5.0), np.arange(4.0))

    def test_singular_values_of_a_first_order_lag(self):
        # 1 / (s + 2): |G(j w)| = 1 / sqrt(w^2 + 4)
        w = np.array([0.01, 2.0, 100.0])
        sv = M.singular_values(np.array([[-2.0]]), np.array([[1.0]]), np.array([[1.0]]), w)
        np.testing.assert_allclose(sv[:, 0], 1 / np.sqrt(w**2 + 4), rtol=1e-12)


# -- the experiment ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    from quadpayload.bridge.analysis.paper import run_paper

    out = tmp_path_factory.mktemp("paper")
    messages: list[str] = []
    metrics = run_paper(out, progress=messages.append)
    return out, metrics, messages


@pytest.fixture(scope="module")
def m(paper_run):
    return paper_run[1]


class TestPaperClaims:
    """Section 4 of the paper, asserted on our nonlinear simulation."""

    def test_h2_has_the_longest_rise_time(self, m):
        assert m["h2"]["rise_time_s"] > m["hinf"]["rise_time_s"]
        assert m["h2"]["rise_time_s"] > m["mixed"]["rise_time_s"]

    def test_hinf_and_mixed_rise_within_25_percent_of_each_other(self, m):
        ri, rm = m["hinf"]["rise_time_s"], m["mixed"]["rise_time_s"]
        assert abs(ri - rm) <= 0.25 * min(ri, rm)

    def test_rms_tilt_rate_lowest_for_h2_highest_for_hinf_mixed_between(self, m):
        t2, ti, tm = (m[d]["rms_tilt_rate_rad_s"] for d in ("h2", "hinf", "mixed"))
        assert t2 < tm < ti

    def test_hinf_and_mixed_swing_more_than_h2(self, m):
        assert m["hinf"]["max_swing_rad"] > m["h2"]["max_swing_rad"]
        assert m["mixed"]["max_swing_rad"] > m["h2"]["max_swing_rad"]

    def test_mixed_low_frequency_singular_value_as_small_as_hinf_and_below_h2(self, m):
        li, lm, l2 = (m[d]["lowfreq_sv"] for d in ("hinf", "mixed", "h2"))
        assert lm <= 2 * li and li <= 2 * lm
        assert lm < l2

    @pytest.mark.parametrize("design", ["h2", "hinf", "mixed"])
    def test_payload_within_2_cm_at_20_s_without_saturation(self, m, design):
        assert m[design]["final_error_m"] < 0.02
        assert m[design]["saturation_time_s"] == 0.0
        assert m[design]["max_rotor_rad_s"] < 1000.0
        assert m[design]["min_rotor_rad_s"] > 0.0

    def test_mixed_settles_within_6_s(self, m):
        assert m["mixed"]["settling_time_s"] is not None
        assert m["mixed"]["settling_time_s"] <= 6.0

    def test_star_tracked_below_10_cm_rms_at_the_stated_speed(self, m):
        assert m["star"]["rms_error_m"] < 0.10
        assert m["star"]["mean_speed_m_s"] > 0.3

    def test_claims_in_the_report_agree_with_these_tests(self, m):
        assert all(c["holds"] for c in m["claims"]), [c for c in m["claims"] if not c["holds"]]


class TestOutputs:
    def test_metrics_json_has_the_issue_keys(self, paper_run):
        out, _, _ = paper_run
        data = json.loads((out / "metrics.json").read_text())
        keys = {
            "rise_time_s",
            "settling_time_s",
            "overshoot",
            "rms_tilt_rate_rad_s",
            "max_swing_rad",
            "max_rotor_rad_s",
            "final_error_m",
            "lowfreq_sv",
        }
        for design in ("h2", "hinf", "mixed"):
            assert keys <= set(data[design])
            assert all(data[design][k] is None or math.isfinite(data[design][k]) for k in keys)
        assert math.isfinite(data["star"]["rms_error_m"])

    def test_figures_are_png_files_linked_from_the_report(self, paper_run):
        out, _, _ = paper_run
        report = (out / "report.md").read_text()
        for name in (
            "fig3_position.png",
            "fig4_attitude.png",
            "fig5_swing.png",
            "fig6_h2_performance.png",
            "fig7_singular_values.png",
            "star.png",
        ):
            data = (out / name).read_bytes()
            assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
            assert f"]({name})" in report
        assert "| 10-90 % rise time [s] |" in report
        assert "m/s" in report.split("## Star trajectory")[1]

    def test_progress_is_reported_while_it_runs(self, paper_run):
        _, _, messages = paper_run
        assert any("synthesizing" in s for s in messages)
        assert any("star" in s for s in messages)
        assert len(messages) >= 7


def test_cli_refuses_a_bad_design_file_with_one_line(tmp_path, capsys):
    from quadpayload.bridge.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text("mixed_gamma = [\n")
    assert main(["paper", "--out", str(tmp_path / "o"), "--design", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "Traceback" not in err


@pytest.mark.slow
@pytest.mark.parametrize(
    "design",
    [
        "h2",
        "mixed",
        pytest.param(
            "hinf",
            marks=pytest.mark.xfail(
                reason="the default H-inf gain is linearly unstable with a first-order motor "
                "lag above about 15 ms (eigenvalues of the lag-augmented closed loop, pinned "
                "by test_synthesis.py::test_a_30_ms_motor_lag_destabilizes_the_hinf_gain_only); "
                "see docs/paper.md",
                # It diverges (a non-finite state at t = 7.8 s) or misses the target; any
                # other error (a broken import, a TypeError) is a failure, not this one.
                raises=(ModelError, AssertionError),
                strict=True,
            ),
        ),
    ],
)
def test_step_with_30_ms_motor_lag_and_input_noise_still_reaches_the_target(airframe, design):
    from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
    from quadpayload.bridge.control.law import LawConfig, TrackingLaw
    from quadpayload.bridge.control.reference import StepReference
    from quadpayload.bridge.control.synthesis import synthesize
    from quadpayload.sim.plant.model import Plant

    plant = Plant.from_airframe(airframe)
    K = synthesize(design, airframe).K
    cfg = SimConfig(duration_s=20.0, motor_lag_s=0.03, noise_std_rad_s=5.0, seed=3)
    tr = simulate(
        plant, TrackingLaw(K, LawConfig(plant.omega_max_rad_s)), StepReference(plant), cfg
    )
    assert np.linalg.norm(tr.position_m[-1] - np.array([-1.0, 1.0, 1.0])) < 0.02
    assert not tr.saturated.any()
