"""The estimate-vs-truth figures' band check (the figures themselves: test_estimation_flight)."""

from __future__ import annotations

import math

import numpy as np

from quadpayload.bridge.analysis.estimation_plot import SIGMAS, in_band_fraction, plot_estimate


def test_the_band_holds_what_lies_within_three_sigma_and_skips_what_is_unknown():
    xhat = np.zeros(6)
    std = np.full(6, 0.1)
    truth = np.array([0.0, 0.29, -0.3, 0.31, np.nan, -1.0])  # 3 of the 5 known inside
    assert SIGMAS == 3.0
    assert in_band_fraction(xhat, std, truth) == 3 / 5
    assert math.isnan(in_band_fraction(xhat, std, np.full(6, np.nan)))


def test_a_log_without_an_estimator_file_draws_nothing(tmp_path):
    assert plot_estimate(tmp_path) == ([], {})
