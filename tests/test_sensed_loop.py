"""The closed loop with the vehicle's sensor models and the bridge's estimator (campaigns'
``--state-source estimate``): the models' truth, what the law flies on, determinism, and the
estimator's failure ending a run."""

from __future__ import annotations

import numpy as np
import pytest

from quadpayload.bridge.analysis import sensed_loop as sl
from quadpayload.bridge.analysis.campaign import run
from quadpayload.bridge.analysis.closed_loop import SimConfig
from quadpayload.bridge.flight.mission import MissionSpec
from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant import state as st
from quadpayload.sim.plant.model import Plant, accelerations
from quadpayload.sim.plant.sensing.truth import quad_truth
from quadpayload.sim.vehicle.telemetry import Snapshot

AIRFRAME = Airframe.from_file()


@pytest.fixture(scope="module")
def gains():
    from quadpayload.bridge.control.synthesis import synthesize

    return synthesize("mixed", AIRFRAME)


def _setup(gains, source, duration_s=2.0):
    mission = MissionSpec(kind="step", step_at_s=0.0, duration_s=duration_s)
    return run.Setup(AIRFRAME, gains, mission, SimConfig(), state_source=source)


def test_the_models_read_what_the_vehicles_telemetry_derives():
    """quad_truth (what the campaign's sensor models sample) against the vehicle's Snapshot
    (what its sensor models sample) at random states: the same numbers."""
    plant = Plant.from_airframe(AIRFRAME)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = np.zeros(st.N_STATES)
        x[st.ALPHA] = np.pi / 2
        x += rng.normal(0.0, 0.3, st.N_STATES)
        omega = AIRFRAME.hover_speed_rad_s * rng.uniform(0.8, 1.2, 4)
        qdd = accelerations(plant, x, omega, np.zeros(3))
        snap = Snapshot(1.25, x, qdd, omega / AIRFRAME.omega_max_rad_s, AIRFRAME.cable_length_m,
                        AIRFRAME.payload_mass_kg, AIRFRAME.gravity_m_s2)  # fmt: skip
        t = quad_truth(1.25, x, qdd, AIRFRAME.cable_length_m, AIRFRAME.gravity_m_s2)
        assert t.position_ned_m == pytest.approx(snap.quad_position_ned, abs=1e-12)
        assert t.velocity_ned_m_s == pytest.approx(snap.quad_velocity_ned, abs=1e-12)
        assert t.euler_rad == pytest.approx(snap.euler, abs=1e-12)
        assert t.rates_frd_rad_s == pytest.approx(snap.rates_frd, abs=1e-12)
        assert t.specific_force_frd_m_s2 == pytest.approx(snap.specific_force_frd, abs=1e-12)


def test_scaled_realism_scales_every_noise_and_sets_the_latencies():
    base = sl.nominal_realism()
    r = sl.scaled_realism(base, 2.0, 0.02)
    for f in sl.NOISE_FIELDS:
        assert getattr(r, f) == pytest.approx(2.0 * getattr(base, f)), f
    assert r.est_latency_s == r.cable_latency_s == 0.02
    assert r.cable_bits == base.cable_bits and r.est_rate_hz == base.est_rate_hz


def test_the_law_flies_the_estimate_and_a_run_is_a_function_of_its_seed(gains):
    params = {"sensor_noise_scale": 1.0, "sensor_latency_s": 0.01}
    truth_row, truth = run.fly_traced(_setup(gains, "truth"), 0, 5, params)
    row, traj = run.fly_traced(_setup(gains, "estimate"), 0, 5, params)
    again, traj_again = run.fly_traced(_setup(gains, "estimate"), 0, 5, params)
    other, traj_other = run.fly_traced(_setup(gains, "estimate"), 0, 6, params)
    assert row == again
    np.testing.assert_array_equal(traj.x, traj_again.x)
    assert not np.array_equal(traj.x, traj_other.x)
    # On the estimate, the flight is not the truth's, yet follows it closely over the step.
    pos = list(st.PAYLOAD_POSITION)
    gap = np.max(np.linalg.norm(traj.x[:, pos] - truth.x[:, pos], axis=1))
    assert 1e-4 < gap < 0.05, gap
    assert not traj.stopped and row["failure"] in ("", "not_settled")
    # The rotors held the hover speeds until the estimator's first estimate (one latency in).
    held = np.all(traj.omega_cmd == traj.omega_cmd[0], axis=1)
    assert held[0] and not held[-1]
    assert 1 <= np.argmin(held) <= 10


def test_an_estimator_unfit_to_fly_on_ends_the_run(gains):
    """Twenty times the nominal sensor noise: the estimator's bounds fail and the run ends
    there as the flight hands back ("estimator"); the same run on the truth flies on."""
    params = {"sensor_noise_scale": 20.0}
    row, traj = run.fly_traced(_setup(gains, "estimate"), 0, 3, params)
    assert not row["success"] and row["failure"] == "estimator"
    assert traj.stopped == "estimator" and traj.t_s[-1] < 2.0
    assert run.fly_traced(_setup(gains, "truth"), 0, 3, params)[1].stopped == ""
