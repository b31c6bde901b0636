"""`quadpayload synth` with the augmented model and --robust."""

from __future__ import annotations

import pytest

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


def test_nominal_gains_files_carry_their_margins(tmp_path, capsys):
    # docs/paper.md measured the paper's H-infinity gain going unstable between 10 and 15 ms
    # of rotor lag; the certificate, computed without the synthesis, says the same.
    from quadpayload.bridge.control.gains_file import DesignResult

    out = tmp_path / "hinf.json"
    assert main(["synth", "--design", "hinf", "-o", str(out)]) == 0
    res = DesignResult.load(out)
    assert 0.010 < res.margins["rotor_lag_s"] < 0.015
    assert res.margins["disk_gain_db"] < 6.0  # the paper's gains miss the goal
    assert "rotor lag up to" in capsys.readouterr().out


@pytest.mark.slow
def test_robust_synth_prints_every_vertex_and_writes_the_box(tmp_path, capsys):
    # two vertices (rotor lag 10 and 60 ms) keep it to about half a minute
    cfg = tmp_path / "r2.toml"
    cfg.write_text(
        "mixed_gamma = 0.2\n[hinf]\nposition = 1.0\nintegral = 0.3\n"
        "[model]\nrotor_lag_s = 0.03\ndelay_s = 0.004\ncontrol_rate_hz = 250.0\n"
        "[robust]\npayload_mass_scale = [1.0, 1.0]\ncable_length_scale = [1.0, 1.0]\n"
        "rotor_lag_s = [0.01, 0.06]\n[certify]\nmin_delay_s = 0.04\n"
    )
    out = tmp_path / "r2.json"
    assert main(["synth", "--design", "mixed", "--config", str(cfg), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "stable at the 2 vertices" in text and "loop delay up to" in text
    res = AugmentedResult.load(out)
    assert [v["parameters"]["rotor_lag_s"] for v in res.robust["vertices"]] == [0.01, 0.06]
    assert res.margins["delay_s"] >= 0.04
