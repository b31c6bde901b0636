"""Specification of the design configuration: defaults, TOML loading, validation."""

from __future__ import annotations

import numpy as np
import pytest

from quadpayload.bridge.control.design import (
    DEFAULT_DESIGN_PATH,
    Constraints,
    DesignConfig,
    DesignConfigError,
    Weights,
    config_from_dict,
    load_design_config,
)
from quadpayload.bridge.control.tracking import constraint_output, extended_model, weighted_output
from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import TRACKING_STATE_NAMES


def test_shipped_default_file_equals_the_dataclass_defaults():
    assert load_design_config(DEFAULT_DESIGN_PATH) == DesignConfig()
    assert load_design_config(None) == DesignConfig()


def test_plain_data_round_trip():
    cfg = DesignConfig(hinf_gamma=0.2, constraints=Constraints(outputs={"beta": 0.2}))
    assert config_from_dict(cfg.to_dict()) == cfg


def test_default_weights_follow_the_paper_split():
    cfg = DesignConfig()
    # H-infinity weighs position error and its integral only ...
    hinf = cfg.hinf.state_vector()
    assert set(np.flatnonzero(hinf)) == {0, 2, 4, 16, 17, 18}
    # ... H2 weighs attitude, rates and inputs (and a little integral, for observability).
    h2 = cfg.h2.state_vector()
    assert all(h2[TRACKING_STATE_NAMES.index(n)] > 0 for n in ("phi", "theta", "psi", "dphi"))
    assert cfg.h2.input > 0


def test_weighted_output_drops_zero_rows_and_keeps_units():
    out = weighted_output(Weights(position=2.0, input=0.5))
    assert out.names == ("xP", "yP", "zP", "du1", "du2", "du3", "du4")
    e = np.zeros(19)
    e[2] = 0.25  # 25 cm of y error
    du = np.array([4.0, 0.0, 0.0, 0.0])
    z = out.C @ e + out.D @ du
    np.testing.assert_allclose(z, [0, 0.5, 0, 2.0, 0, 0, 0])


def test_extended_model_has_the_shape_of_eq_10(airframe):
    m = extended_model(airframe)
    assert m.Abar.shape == (19, 19) and m.Bu.shape == (19, 4) and m.Bw.shape == (19, 4)
    # integral rows select the payload position errors; the integrals feed nothing back
    np.testing.assert_array_equal(m.Abar[16:, [0, 2, 4]], np.eye(3))
    assert not m.Abar[:, 16:].any() and not m.Bu[16:].any()
    np.testing.assert_array_equal(m.Bu, m.Bw)
    assert m.Bu[5] == pytest.approx(np.full(4, 7.0e-3), rel=0.01)  # zP'' row of A.5


def test_constraint_output_selects_the_named_states():
    zc = constraint_output(Constraints(outputs={"theta": 0.3, "izP": 2.0}))
    assert zc.names == ("theta", "izP")
    assert zc.C[0, 12] == 1 and zc.C[1, 18] == 1 and zc.C.sum() == 2


def _write(tmp_path, text):
    path = tmp_path / "design.toml"
    path.write_text(text)
    return path


def test_a_partial_file_keeps_the_other_defaults(tmp_path):
    cfg = load_design_config(_write(tmp_path, "mixed_gamma = 0.2\n[constraints]\nalpha = 5.0\n"))
    assert cfg.mixed_gamma == 0.2 and cfg.constraints.alpha == 5.0
    assert cfg.h2 == DesignConfig().h2
    assert cfg.constraints.input_max_rad_s == DesignConfig().constraints.input_max_rad_s


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[h2]\ntilt = -1.0\n", r"\[h2\] tilt must be a finite number >= 0"),
        ("[h2]\ntlit = 1.0\n", r"\[h2\]: unknown key tlit"),
        ("[hinf]\nposition = 'big'\n", r"\[hinf\] position must be a finite number"),
        ("gamma = 3\n", "unknown key gamma"),
        ("mixed_gamma = 0\n", "mixed_gamma must be a finite number > 0"),
        ("[constraints]\ninput_max_rad_s = nan\n", "input_max_rad_s must be"),
        ("[constraints]\ninitial_error = [1.0, 2.0]\n", "initial_error must be 19 finite"),
        ("[constraints.outputs]\nroll = 0.3\n", "unknown state 'roll'"),
        ("[constraints]\napply_to = ['lqr']\n", "apply_to"),
        ("[scaling]\nangle_rad = 0\n", r"scaling.angle_rad must be a finite number > 0"),
        ("h2 = 3\n", r"\[h2\] must be a table"),
        ("[h2\n", "not valid TOML"),
    ],
)
def test_malformed_files_name_the_file_and_the_key(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(DesignConfigError, match=message) as info:
        load_design_config(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, QuadPayloadError)


def test_a_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(DesignConfigError, match="cannot read"):
        load_design_config(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"initial_error": ":"}, "initial_error must be a list of 19 numbers"),
        ({"initial_error": [1.0, "a"] + [0.0] * 17}, "initial_error must be a list"),
        ({"outputs": 3}, "outputs must be a table"),
        ({"apply_to": "hinf"}, "apply_to must be a list"),
        ({"apply_to": [1]}, "apply_to must be a list"),
    ],
)
def test_wrongly_typed_constraint_values_are_refused(values, message):
    with pytest.raises(DesignConfigError, match=message):
        config_from_dict({"constraints": values})
