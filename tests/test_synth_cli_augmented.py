"""`quadpayload synth` with the augmented model and --robust."""

from __future__ import annotations

from quadpayload.bridge.cli import main
from quadpayload.bridge.control.robust import AugmentedResult


def test_lag_and_delay_flags_make_an_augmented_gains_file(tmp_path, capsys):
    out = tmp_path / "lqr.json"
    argv = ["synth", "--design", "lqr", "--rotor-lag", "0.03", "--delay", "0.004",
            "--control-rate", "250", "-o", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "rotor lag up to" in capsys.readouterr().out
    res = AugmentedResult.load(out)
    assert res.K.shape == (4, 27)
    assert res.model["rotor_lag_s"] == 0.03 and res.model["control_rate_hz"] == 250.0
    assert res.margins["rotor_lag_s"] > 0.03


def test_robust_lqr_is_a_one_line_user_error(capsys):
    assert main(["synth", "--design", "lqr", "--robust"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no robust form" in err
