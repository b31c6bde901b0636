"""``quadpayload synth --min-gamma / --config / --solver``: what each option changes in the gains
file it writes (in this process, through ``quadpayload.bridge.cli.main``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadpayload.bridge.cli import main
from quadpayload.bridge.control.design import DEFAULT_DESIGN_PATH


def _synth(tmp_path, capsys, name: str, *args: str) -> dict:
    out = tmp_path / f"{name}.json"
    assert main(["synth", *args, "-o", str(out)]) == 0, capsys.readouterr().err
    capsys.readouterr()
    return json.loads(out.read_text())


def _stable(gains: dict) -> bool:
    poles = np.array([complex(*p) if isinstance(p, list) else complex(p) for p in gains["poles"]])
    return bool(np.all(poles.real < 0))


@pytest.mark.slow  # three H-infinity syntheses, ~15 s
def test_min_gamma_finds_the_smallest_feasible_bound(tmp_path, capsys):
    best = _synth(tmp_path, capsys, "min", "--design", "hinf", "--min-gamma")
    g = best["bounds"]["hinf"]
    assert 0 < g < 1 and _stable(best)
    # a bound 10 % above it is feasible and is the bound the file states; 10 % below is not
    above = _synth(tmp_path, capsys, "above", "--design", "hinf", "--gamma", f"{1.1 * g:.6g}")
    assert above["bounds"]["hinf"] == pytest.approx(1.1 * g, rel=1e-5)
    assert main(["synth", "--design", "hinf", "--gamma", f"{0.9 * g:.6g}",
                 "-o", str(tmp_path / "below.json")]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error" in err
    assert not (tmp_path / "below.json").exists()


def test_config_file_values_reach_the_design(tmp_path, capsys):
    """A copy of the default config with another mixed_gamma: the mixed design's H-infinity
    bound is that value, and the file records the config it was made with."""
    text = DEFAULT_DESIGN_PATH.read_text()
    assert "mixed_gamma = 0.11\n" in text
    cfg = tmp_path / "wide.toml"
    cfg.write_text(text.replace("mixed_gamma = 0.11\n", "mixed_gamma = 0.2\n"))
    gains = _synth(tmp_path, capsys, "wide", "--design", "mixed", "--config", str(cfg))
    assert gains["bounds"]["hinf"] == pytest.approx(0.2, rel=1e-6)
    assert gains["config"]["mixed_gamma"] == pytest.approx(0.2)
    assert gains["achieved"]["hinf"] <= 0.2 * (1 + 1e-3) and _stable(gains)


def test_a_broken_config_file_is_one_line_naming_it(tmp_path, capsys):
    cfg = tmp_path / "broken.toml"
    cfg.write_text("mixed_gamma = [\n")
    assert main(["synth", "--design", "mixed", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1 and str(cfg) in err


def test_solver_scs_gives_a_certified_design_too(tmp_path, capsys):
    clarabel = _synth(tmp_path, capsys, "clarabel", "--design", "h2")
    scs = _synth(tmp_path, capsys, "scs", "--design", "h2", "--solver", "SCS")
    assert clarabel["solver"]["name"] == "CLARABEL" and scs["solver"]["name"] == "SCS"
    assert _stable(scs)
    # both minimize the same H2 bound: a first-order solver gets within a few percent
    assert scs["bounds"]["h2"] == pytest.approx(clarabel["bounds"]["h2"], rel=0.05)
    assert scs["achieved"]["h2"] <= scs["bounds"]["h2"] * (1 + 1e-2)


def test_an_unknown_solver_is_one_line(tmp_path, capsys):
    assert main(["synth", "--design", "h2", "--solver", "NOPE",
                 "-o", str(tmp_path / "g.json")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and "NOPE" in err
    assert not (tmp_path / "g.json").exists()
