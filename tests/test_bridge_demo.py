"""``quadpayload demo``: the main job, from the console script, writes its report."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from tests.bridge_harness import ROOT, cli


@pytest.mark.slow  # ~1.5 min in lockstep: two missions through two processes
def test_demo_flies_both_missions_and_writes_the_report(tmp_path):
    out = tmp_path / "demo"
    res = subprocess.run(cli("demo", "--out", str(out), "--lockstep"), capture_output=True,
                         text=True, timeout=900, cwd=ROOT)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == str(out / "report.md")
    # lockstep: vehicle and bridge pinned to one CPU, the same for both (the fastest hand-over)
    starts = ("quadpayload demo: starting", "quadpayload demo: flying")
    lines = [line for line in res.stderr.splitlines() if line.startswith(starts)]
    assert len(lines) == 3
    pins = {line.split("--cpu ")[1].split()[0] for line in lines}
    assert len(pins) == 1 and pins <= {str(c) for c in os.sched_getaffinity(0)}, pins
    report = (out / "report.md").read_text()
    assert "## step (ends in HOLD)" in report and "## star (ends in LAND)" in report
    metrics = json.loads((out / "metrics.json").read_text())
    # The vehicle at its nominal realism, the bridge on its estimator, the figures the true
    # payload's (the vehicle's own log). Measured (robust-mixed): step 3.1 cm final, star 2.0
    # cm RMS, 4.0 cm peak; the mixed design's 3 cm goal is test_estimation_flight.py's.
    assert metrics["step"]["final_error_m"] < 0.04
    assert metrics["star"]["rms_error_m"] < 0.03
    assert metrics["star"]["peak_error_m"] < 0.05
    assert metrics["step"]["end_reason"] == metrics["star"]["end_reason"] == "mission complete"
    for m in metrics.values():  # how each flight flew, and the estimator's figures (issue 15)
        assert (m["state_source"], m["realism"], m["motor_lag_s"]) == ("estimate", "nominal", 0.03)
        est = m["estimation"]
        assert {
            "payload_position_rms_m",
            "cable_angle_rms_rad",
            "cable_rate_rms_rad_s",
            "attitude_rms_rad",
            "nees_in_band_fraction",
            "outliers_dropped",
        } <= set(est)
        assert 0 < est["payload_position_rms_m"] <= 0.02
        assert 0.0 <= est["nees_in_band_fraction"] <= 1.0
    assert "| tracking | value | estimation | value |" in report
    for mission in ("step", "star"):
        assert (out / mission / "flight.tlog").stat().st_size > 0
        assert (out / mission / "payload_position.png").exists()
        # the estimate against the truth with its 3-sigma band, shown in the report
        assert (out / mission / "estimate_cable_angles.png").stat().st_size > 10_000
        assert f"({mission}/estimate_cable_angles.png)" in report
