"""The one validator of positive finite parameters, and that the dataclasses use it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadpayload.bridge.control.law import LawConfig, LawError
from quadpayload.firmware_params.validate import check_positive


class _Mine(ValueError):
    pass


@pytest.mark.parametrize("value", [1, 0.5, 1e-300, np.float64(2.0), np.int64(3)])
def test_finite_positive_numbers_pass_as_floats(value):
    out = check_positive("x", value, _Mine)
    assert out == float(value) and type(out) is float


@pytest.mark.parametrize("value", [0, 0.0, -1.0, math.nan, math.inf, -math.inf, True, "1", None])
def test_zero_negative_nonfinite_and_non_numbers_are_refused_with_the_callers_error(value):
    with pytest.raises(_Mine, match=r"^speed_m_s must be a finite number > 0, got "):
        check_positive("speed_m_s", value, _Mine)


def test_allow_zero_accepts_zero_only():
    assert check_positive("lag_s", 0.0, _Mine, allow_zero=True) == 0.0
    with pytest.raises(_Mine, match=">= 0"):
        check_positive("lag_s", -1e-12, _Mine, allow_zero=True)


def test_a_parameter_dataclass_refuses_through_it():
    with pytest.raises(LawError, match="max_dt_s must be a finite number > 0, got nan"):
        LawConfig(omega_max_rad_s=100.0, max_dt_s=math.nan)
