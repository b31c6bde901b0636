"""`quadpayload synth` with the augmented model and --robust."""

from __future__ import annotations

import subprocess
import sys

from quadpayload.bridge.control.robust import AugmentedResult


def _synth(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "quadpayload.bridge.cli", "synth", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_lag_and_delay_flags_make_an_augmented_gains_file(tmp_path):
    out = tmp_path / "lqr.json"
    p = _synth(
        "--design",
        "lqr",
        "--rotor-lag",
        "0.03",
        "--delay",
        "0.004",
        "--control-rate",
        "250",
        "-o",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    assert "rotor lag up to" in p.stdout
    res = AugmentedResult.load(out)
    assert res.K.shape == (4, 27)
    assert res.model["rotor_lag_s"] == 0.03 and res.model["control_rate_hz"] == 250.0
    assert res.margins["rotor_lag_s"] > 0.03


def test_robust_lqr_is_a_one_line_user_error():
    p = _synth("--design", "lqr", "--robust")
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "no robust form" in p.stderr
