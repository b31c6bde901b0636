"""The compiled closed loop on the estimate (what estimate campaigns fly) is the Python loop
with the sensor models and the estimator (``simulate`` with ``SensedState``), to the bit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from quadpayload.bridge.analysis import sensed_loop as sl
from quadpayload.bridge.analysis.campaign import build_box, run
from quadpayload.bridge.analysis.campaign.sampling import plan
from quadpayload.bridge.analysis.closed_loop import Envelope, SimConfig
from quadpayload.bridge.control.flight_designs import make_flight_law
from quadpayload.bridge.control.law import LawConfig, TrackingLaw
from quadpayload.bridge.flight.mission import MissionSpec
from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.model import Plant

AIRFRAME = Airframe.from_file()
FIELDS = ("t_s", "x", "x_d", "u_d", "omega_cmd", "omega_applied", "du", "ebar", "saturated")


@pytest.fixture(scope="module")
def gains():
    from quadpayload.bridge.control.synthesis import synthesize

    return synthesize("mixed", AIRFRAME)


def _both(gains, params, seed, duration_s=3.0, command_delay_s=0.0, law_factory=None, **sim):
    """The same run on both paths: (Python trajectory, compiled trajectory, Python calls the
    compiled path made)."""
    plant = Plant.from_airframe(AIRFRAME)
    true_plant = Plant.from_airframe(run.true_airframe(AIRFRAME, params))
    reference, duration = MissionSpec(kind="step", step_at_s=0.0, duration_s=duration_s).build(
        plant, np.zeros(3)
    )
    x0 = run.initial_state(reference.initial_state, params, seed)
    config = SimConfig(duration_s=duration, hybrid_cable=True, seed=seed,
                       motor_lag_s=params.get("motor_tau_s", 0.0),
                       loop_delay_s=params.get("loop_delay_s", 0.0), **sim)  # fmt: skip
    realism, lag_s = run.sensors(params)
    envelope = Envelope(0.8, 3.0)
    out = []
    for compiled in (False, True):
        law = (law_factory or (lambda: TrackingLaw(gains.K, LawConfig(AIRFRAME.omega_max_rad_s))))()
        out.append(sl.simulate_on_estimate(
            plant, true_plant, law, reference, config, realism, seed, x0=x0, envelope=envelope,
            motor_lag_s=lag_s, command_delay_s=command_delay_s, compiled=compiled,
        ))  # fmt: skip
    return out


def _assert_same(a, b):
    assert a.stopped == b.stopped
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.fixture
def python_runs(monkeypatch):
    """How many runs went through the Python loop (``simulate`` with an observer)."""
    calls = []
    real = sl.simulate

    def counting(*args, **kwargs):
        calls.append(kwargs.get("observer"))
        return real(*args, **kwargs)

    monkeypatch.setattr(sl, "simulate", counting)
    return calls


def test_box_samples_fly_the_same_on_both_paths(gains, python_runs):
    """Eight samples of the default box (mass, cable, rotor lag, loop delay, noise scale,
    latency, initial swing and offset): bitwise the same trajectories, including the runs the
    estimator ends, and the compiled path flew them itself (one Python run per sample: the
    reference)."""
    box = build_box(AIRFRAME)
    entries = plan(box, 8, 5, "lhs")
    stopped = set()
    for _, seed, params in entries:
        a, b = _both(gains, params, seed)
        _assert_same(a, b)
        stopped.add(a.stopped)
    assert len(python_runs) == len(entries)
    assert stopped & {"", "estimator"}, stopped


def test_nominal_run_with_a_known_command_delay(gains, python_runs):
    """The estimate propagated over a command delay the bridge knows of (a flight's half
    TIMESYNC round trip), noise and lag nominal."""
    a, b = _both(gains, {}, 11, duration_s=2.0, command_delay_s=0.012)
    _assert_same(a, b)
    assert a.stopped == ""
    assert len(python_runs) == 1


def test_what_the_compiled_loop_does_not_cover_flies_the_python_path(gains, python_runs):
    """A law other than a plain TrackingLaw, input noise: the Python loop flies both."""
    a, b = _both(gains, {}, 2, duration_s=1.0, noise_std_rad_s=5.0)
    _assert_same(a, b)
    assert len(python_runs) == 2
    python_runs.clear()

    def prefiltered():
        return make_flight_law(gains, LawConfig(AIRFRAME.omega_max_rad_s), AIRFRAME)

    a, b = _both(gains, {}, 2, duration_s=1.0, law_factory=prefiltered)
    _assert_same(a, b)
    assert len(python_runs) == 2


def test_campaign_rows_are_the_python_paths(gains, monkeypatch):
    """``campaign.run.fly`` on the estimate: the same row as with the compiled loop turned
    off."""
    setup = run.Setup(AIRFRAME, gains, MissionSpec(kind="step", step_at_s=0.0, duration_s=3.0),
                      SimConfig(), state_source="estimate")  # fmt: skip
    params = {"payload_mass_kg": 1.2 * AIRFRAME.payload_mass_kg, "sensor_noise_scale": 1.5}
    compiled = run.fly(setup, 3, 8, params)
    real = sl.simulate_on_estimate
    monkeypatch.setattr(sl, "simulate_on_estimate",
                        lambda *a, **kw: real(*a, **{**kw, "compiled": False}))  # fmt: skip
    python = run.fly(setup, 3, 8, params)
    assert compiled.keys() == python.keys()
    for key, value in compiled.items():
        assert value == python[key] or (value != value and python[key] != python[key]), key


def test_a_longer_latency_than_the_law_period_holds(gains):
    """Sensor latency of 30 ms (the box's top) over a 0.1 s position offset: same runs."""
    a, b = _both(gains, {"sensor_latency_s": 0.03, "position_offset_m": 0.1}, 4, duration_s=2.0)
    _assert_same(a, b)


def test_other_rates_fly_the_same(gains):
    """500 Hz physics under a 125 Hz law (the streams then run at the law's rate): the same
    on both paths."""
    config = replace(SimConfig(), physics_rate_hz=500.0, control_rate_hz=125.0)
    assert config.substeps == 4
    a, b = _both(gains, {"motor_tau_s": 0.02}, 6, duration_s=1.5, physics_rate_hz=500.0,
                 control_rate_hz=125.0)  # fmt: skip
    _assert_same(a, b)


def test_the_robust_design_flies_the_same_on_both_paths(python_runs):
    """The default flight design (robust mixed, designed on the rotor lag and delay: an
    ``AugmentedLaw`` with its rotor observer) on three box samples: bitwise the same, flown
    by the compiled loop."""
    from quadpayload.bridge.control.augmented_law import AugmentedLaw
    from quadpayload.bridge.control.flight_designs import synthesize_named

    robust = synthesize_named("robust-mixed", AIRFRAME)

    def law():
        made = make_flight_law(robust, LawConfig(AIRFRAME.omega_max_rad_s), AIRFRAME,
                               prefilter=False)  # fmt: skip
        assert type(made) is AugmentedLaw
        return made

    entries = plan(build_box(AIRFRAME), 3, 9, "lhs")
    for _, seed, params in entries:
        a, b = _both(None, params, seed, law_factory=law)
        _assert_same(a, b)
    assert len(python_runs) == len(entries)
