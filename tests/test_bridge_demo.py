"""``quadpayload demo``: the main job, from the console script, writes its report."""

from __future__ import annotations

import json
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
    report = (out / "report.md").read_text()
    assert "## step (ends in HOLD)" in report and "## star (ends in LAND)" in report
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["step"]["final_error_m"] < 0.02
    assert metrics["star"]["peak_error_m"] < 0.05
    assert metrics["step"]["end_reason"] == metrics["star"]["end_reason"] == "mission complete"
    for m in metrics.values():  # how each flight flew (issue 15)
        assert (m["state_source"], m["realism"], m["motor_lag_s"]) == ("truth", "ideal", 0.0)
    for mission in ("step", "star"):
        assert (out / mission / "flight.tlog").stat().st_size > 0
        assert (out / mission / "payload_position.png").exists()
