"""The reference prefilter: jumps become moves of the linearized plant, smooth references pass."""

from __future__ import annotations

import numpy as np
import pytest

from quadpayload.bridge.analysis import metrics
from quadpayload.bridge.control.prefilter import Prefilter, PrefilterConfig, PrefilterError
from quadpayload.bridge.control.reference import ReferenceSample, StarReference, StepReference
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe
from quadpayload.sim.plant.model import Plant, linearize
from quadpayload.sim.plant.state import PAYLOAD_POSITION

AIRFRAME = Airframe.from_file(DEFAULT_PARAMS_PATH)
PLANT = Plant.from_airframe(AIRFRAME)
LIN = linearize(PLANT)


def test_a_smooth_reference_passes_unchanged():
    star = StarReference(PLANT, segment_s=3.0)
    f = Prefilter(LIN.A, LIN.B)
    x0 = star.initial_state
    for k in range(0, 3000, 7):
        t = k * 0.004
        raw = star.sample(t)
        out = f(t, x0, raw)
        assert out.x_d == pytest.approx(raw.x_d, abs=1e-12)
        assert out.u_d == pytest.approx(raw.u_d, abs=1e-9)


def test_a_jump_becomes_a_trajectory_of_the_linearized_plant():
    # The paper's step: the filtered reference must satisfy x_f' = A (x_f - x_d) + B (u_f - u_d)
    # (deviations from the target hover, which is an equilibrium), checked by central
    # differences of the prefilter's own output.
    step = StepReference(PLANT)
    f = Prefilter(LIN.A, LIN.B)
    raw = step.sample(0.0)
    h = 1e-4
    times = [0.0] + [t + d for t in np.arange(0.5, 4.0, 0.5) for d in (-h, 0.0, h)]
    samples = {round(t, 6): f(t, step.initial_state, raw) for t in times}  # in time order
    for t in np.arange(0.5, 4.0, 0.5):
        a, b, c = (samples[round(t + d, 6)] for d in (-h, 0.0, h))
        xdot = (c.x_d - a.x_d) / (2 * h)
        model = LIN.A @ (b.x_d - raw.x_d) + LIN.B @ (b.u_d - raw.u_d)
        assert xdot == pytest.approx(model, abs=1e-5 * max(1.0, np.abs(model).max()))


def test_the_filtered_step_has_no_overshoot_and_settles_in_four_seconds():
    step = StepReference(PLANT)
    f = Prefilter(LIN.A, LIN.B)
    t = np.arange(0.0, 10.0, 0.01)
    p = np.array(
        [f(tk, step.initial_state, step.sample(tk)).x_d[list(PAYLOAD_POSITION)] for tk in t]
    )
    target = np.array(step.target_m)
    assert p[0] == pytest.approx(np.zeros(3), abs=1e-12)  # starts where the payload is
    progress = metrics.step_progress(p, np.zeros(3), target)
    assert metrics.overshoot(progress) < 0.01
    err = np.linalg.norm(p - target, axis=1)
    assert metrics.settling_time(t, err, 0.05 * np.linalg.norm(target)) < 4.0


def test_a_second_jump_is_taken_out_too():
    step = StepReference(PLANT, t_step_s=2.0)
    f = Prefilter(LIN.A, LIN.B)
    x0 = step.initial_state
    before = f(1.996, x0, step.sample(1.996))
    after = f(2.0, x0, step.sample(2.0))
    # the filtered set-point does not move when the raw one jumps
    assert after.x_d[list(PAYLOAD_POSITION)] == pytest.approx(
        before.x_d[list(PAYLOAD_POSITION)], abs=1e-6
    )
    assert np.abs(step.sample(2.0).x_d - step.sample(1.996).x_d).max() > 0.9


def test_a_non_finite_sample_is_refused_and_changes_nothing():
    step = StepReference(PLANT, t_step_s=1.0)
    f = Prefilter(LIN.A, LIN.B)
    x0 = step.initial_state
    f(0.0, x0, step.sample(0.0))
    x_bad = step.sample(0.5).x_d.copy()
    x_bad[list(PAYLOAD_POSITION)[0]] = np.nan
    bad = ReferenceSample(x_bad, step.sample(0.5).u_d)
    with pytest.raises(PrefilterError):
        f(0.5, x0, bad)
    # the jump at 1 s is still taken out: the filter's state did not take the NaN
    after = f(1.0, x0, step.sample(1.0))
    assert after.x_d[list(PAYLOAD_POSITION)] == pytest.approx(np.zeros(3), abs=1e-9)


def test_bad_settings_are_refused():
    with pytest.raises(PrefilterError, match="input"):
        PrefilterConfig(input=0.0)
    with pytest.raises(PrefilterError, match="velocity"):
        PrefilterConfig(velocity=float("nan"))


def test_a_step_whose_time_steps_vary_filters_as_with_exact_transitions():
    # Flown on the estimate in real time the law's times come from the wall clock: every
    # step differs. The composed transitions (no matrix exponential per call) must give the
    # filtered step of exact ones: after the jump the offset from the raw reference follows
    # d' = (A - B K) d, here propagated with scipy's expm of every step.
    import scipy.linalg

    step = StepReference(PLANT)
    f = Prefilter(LIN.A, LIN.B)
    acl = f.A - f.B @ f.K
    rng = np.random.default_rng(3)
    t, t_prev, d, checked = 0.0, 0.0, None, 0
    while t < 6.0:
        out = f(t, step.initial_state, step.sample(t))
        offset = out.x_d - step.sample(t).x_d
        if d is not None:
            d = scipy.linalg.expm(acl * (t - t_prev)) @ d
            assert offset == pytest.approx(d, abs=1e-9)
            checked += 1
        elif t > 0.6:  # past the jump at 0.5 s
            d = offset
        t_prev = t
        t += float(rng.uniform(0.0005, 0.02))
    assert checked > 300 and np.abs(d).max() > 1e-3  # the offset was still decaying


def _engaged_hold(design: str, perturbation: dict[int, float]):
    """The robust (augmented) or the paper's mixed law behind the prefilter, engaged at the
    hover with ``perturbation`` added to the state, the rotors at the hover speeds and the
    reference a hold at the hover."""
    from quadpayload.bridge.control.flight_designs import make_flight_law, shipped_gains
    from quadpayload.bridge.control.law import LawConfig
    from quadpayload.bridge.control.synthesis import synthesize
    from quadpayload.sim.plant.model import hover

    gains = shipped_gains(design, AIRFRAME) if design == "robust-mixed" else synthesize(
        design, AIRFRAME
    )
    law = make_flight_law(gains, LawConfig(omega_max_rad_s=AIRFRAME.omega_max_rad_s), AIRFRAME)
    h = hover(PLANT)
    x0 = h.x0.copy()
    for i, v in perturbation.items():
        x0[i] += v
    hold = ReferenceSample(h.x0.copy(), h.u0.copy())
    law.engage(0.0, x0, hold, h.u0.copy())
    return law, x0, hold, h


@pytest.mark.parametrize("design", ["robust-mixed", "mixed"])
def test_an_engagement_off_the_reference_is_bumpless_and_leaves_the_integrators_at_the_trim(
    design,
):
    # A 5 mrad pitch and 1 cm/s at the take-over (what the vehicle's own hold leaves): the
    # first command is the rotor speeds in use, and the integrators hold nothing but the trim
    # (zero here: the rotors are at the hover speeds), since the prefilter's correction of
    # the feed-forward passes by itself.
    from quadpayload.sim.plant.state import THETA

    law, x0, hold, h = _engaged_hold(design, {THETA: 0.005, 1: 0.01})
    assert law.integral_m_s == pytest.approx(np.zeros(3), abs=1e-9)
    assert law.update(0.0, x0, hold) == pytest.approx(h.u0, abs=1e-6)


def test_a_pitch_at_engagement_does_not_wind_the_payload_away():
    # Before, the integrators took the prefilter's correction on and kept it for their own
    # slow time: the payload drifted 9.4 cm from a 5 mrad pitch (measured 2026-12-17, the
    # robust design, 30 ms rotors); the move the reference model itself makes back is 3 cm.
    from quadpayload.sim.plant.integrate import Integrator
    from quadpayload.sim.plant.state import THETA

    law, x0, hold, h = _engaged_hold("robust-mixed", {THETA: 0.005})
    integ = Integrator(PLANT, x0, motor_lag_s=0.03)
    pos = list(PAYLOAD_POSITION)
    drift = 0.0
    for k in range(8 * 250):
        u = law.update(k * 0.004, integ.x.copy(), hold)
        integ.step(u, 4)
        drift = max(drift, float(np.linalg.norm(integ.x[pos] - h.x0[pos])))
    assert drift < 0.04, f"the payload drifted {drift * 100:.1f} cm"
