"""Margin certificates (bridge.control.margins) against closed forms and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from quadpayload.bridge.control import margins as mg


def siso(fn):
    return lambda w: np.array([[fn(1j * w)]])


@pytest.mark.parametrize("k, p", [(3.0, 1.0), (10.0, 2.0), (5.0, 4.0)])
def test_first_order_loop_disk_margin_is_the_closed_form(k, p):
    # L = k / (s - p), k > p > 0 (stable closed loop, pole at p - k): S - T = (s - p - k) /
    # (s - p + k), whose peak is at w = 0: |S - 1/2| = (k + p) / (2 (k - p)), so
    # alpha = 2 (k - p) / (k + p).
    dm = mg.disk_margins(siso(lambda s: k / (s - p)))
    alpha = 2 * (k - p) / (k + p)
    assert dm.loop_alpha[0] == pytest.approx(alpha, rel=1e-4)
    assert dm.all_alpha == pytest.approx(alpha, rel=1e-4)
    gm_db, pm_deg = mg.disk_from_alpha(alpha)
    assert dm.loop_gain_db[0] == pytest.approx(gm_db, rel=1e-3)
    assert dm.loop_phase_deg[0] == pytest.approx(pm_deg, rel=1e-3)


def test_stable_first_order_loop_has_the_full_disk():
    # L = k / (s + a): |S - 1/2| -> 1/2 at high frequency and is below it elsewhere.
    dm = mg.disk_margins(siso(lambda s: 4.0 / (s + 1.0)))
    assert dm.loop_alpha[0] == pytest.approx(2.0, rel=1e-3)
    assert mg.disk_from_alpha(2.0) == (math.inf, 90.0)


def test_six_db_is_thirty_seven_degrees():
    gm, pm = mg.disk_from_alpha(2.0 / 3.0)
    assert gm == pytest.approx(20 * math.log10(2.0), rel=1e-9)
    assert pm == pytest.approx(math.degrees(2 * math.atan(1 / 3)), rel=1e-9)


def test_disk_margin_of_a_second_order_loop_agrees_with_scipy():
    # L = k / (s (s + a)): compute sup |S - 1/2| independently on a dense scipy grid.
    k, a = 6.0, 1.5
    dm = mg.disk_margins(siso(lambda s: k / (s * (s + a))))
    # S - 1/2 = (s^2 + a s - k) / (2 (s^2 + a s + k))
    w = np.logspace(-3, 3, 200_001)
    _, h = scipy.signal.freqresp(([1, a, -k], [2, 2 * a, 2 * k]), w)
    alpha = 1.0 / np.max(np.abs(h))
    assert dm.loop_alpha[0] == pytest.approx(alpha, rel=1e-5)


def test_diagonal_mimo_loop_all_at_once_is_the_worst_loop():
    ks, ps = (3.0, 10.0), (1.0, 2.0)

    def L(w):
        return np.diag([k / (1j * w - p) for k, p in zip(ks, ps, strict=True)])

    dm = mg.disk_margins(L)
    alphas = [2 * (k - p) / (k + p) for k, p in zip(ks, ps, strict=True)]
    assert dm.loop_alpha == pytest.approx(alphas, rel=1e-4)
    assert dm.all_alpha == pytest.approx(min(alphas), rel=1e-4)


def test_coupled_loop_all_at_once_is_not_larger_than_loop_at_a_time():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(3, 3))

    def L(w):
        return (5.0 / (1j * w + 1.0)) * (np.eye(3) + 0.4 * M)

    dm = mg.disk_margins(L)
    assert dm.all_alpha <= min(dm.loop_alpha) + 1e-9
    # mu is at least the spectral radius: the D-scaled bound may not undercut it
    for w in (0.1, 1.0, 10.0):
        S = np.linalg.inv(np.eye(3) + L(w)) - 0.5 * np.eye(3)
        assert mg.mu_upper(S) >= np.max(np.abs(np.linalg.eigvals(S))) - 1e-9
        assert mg.mu_upper(S) <= np.linalg.norm(S, 2) + 1e-9


def test_pade_delay_matches_the_exponential():
    h = 0.05
    ss = mg.pade_delay(h, 6, 1)
    for w in (1.0, 10.0, 40.0, 60.0):
        assert ss.freq(w)[0, 0] == pytest.approx(np.exp(-1j * w * h), abs=1e-3)


@pytest.mark.parametrize("k", [2.0, 5.0])
def test_delay_margin_of_an_integrator_loop_is_pi_over_2k(k):
    # x' = -k x(t - h): stable iff h < pi / (2 k).
    def stable(h):
        plant = mg.StateSpace(np.zeros((1, 1)), np.eye(1), np.eye(1), np.zeros((1, 1)))
        law = mg.StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), -k * np.eye(1))
        loop = mg.feedback_matrix(mg.series(mg.pade_delay(h, 8, 1), plant), law)
        return mg.spectral_abscissa(loop) < 0

    h, capped = mg.largest_stable(stable, np.linspace(0.0, 2.0, 41))
    assert not capped
    assert h == pytest.approx(math.pi / (2 * k), rel=2e-3)


def test_largest_stable_refuses_an_unstable_start():
    with pytest.raises(mg.MarginError):
        mg.largest_stable(lambda p: False, [0.0, 1.0])
