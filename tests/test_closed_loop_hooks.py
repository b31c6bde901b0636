"""The closed loop's campaign hooks: loop delay, hybrid cable, early stop, compiled loop.

Each is checked against an independent computation: a hand-rolled loop that holds every
command back by the delay, the taut-only plant, and a truncation of the full run. The gain
is an LQR from scipy's Riccati solver (as in test_closed_loop.py), not a synthesis.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

from quadpayload.bridge.analysis.closed_loop import (
    Envelope,
    SimConfig,
    SimConfigError,
    simulate,
    simulate_compiled,
)
from quadpayload.bridge.control.law import LawConfig, TrackingLaw
from quadpayload.bridge.control.reference import ReferenceSample, StepReference, tabulate
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import linearize
from quadpayload.sim.plant.state import ALPHA, DALPHA, ZP


@pytest.fixture(scope="module")
def gain(plant):
    lin = linearize(plant)
    Abar = np.zeros((19, 19))
    Abar[:16, :16] = lin.A
    Abar[16 + np.arange(3), [0, 2, 4]] = 1.0
    Bu = np.vstack([lin.B, np.zeros((3, 4))])
    Q = np.diag(np.r_[np.ones(16), np.ones(3)])
    R = np.eye(4) * 1e-4
    P = sla.solve_continuous_are(Abar, Bu, Q, R)
    return np.linalg.solve(R, Bu.T @ P)


def _step(plant, duration_s):
    return StepReference(plant, target_m=(-1.0, 1.0, 1.0), duration_s=duration_s)


def test_loop_delay_holds_each_command_back_by_the_delay(plant, gain):
    """6 ms at 1 kHz: each command reaches the rotors 6 physics steps after its update,
    i.e. 2 steps into the period after next; the rotors hold hover until the first arrives."""
    cfg = SimConfig(duration_s=1.0, loop_delay_s=0.006)
    ref = _step(plant, 1.0)
    traj = simulate(plant, TrackingLaw(gain, LawConfig(plant.omega_max_rad_s)), ref, cfg)

    law = TrackingLaw(gain, LawConfig(plant.omega_max_rad_s))
    n, S, D = cfg.n_updates, cfg.substeps, 6
    t = np.arange(n) * (1.0 / cfg.control_rate_hz)
    x_d, u_d = tabulate(ref, t)
    integ = Integrator(plant, ref.initial_state, dt_s=1e-3, omega=u_d[0].copy())
    cmds, xs = [], []
    hover = np.clip(u_d[0], 0, plant.omega_max_rad_s)
    for k in range(n):
        xs.append(integ.x.copy())
        cmds.append(law.update(t[k], integ.x, ReferenceSample(x_d[k], u_d[k])))
        if k == n - 1:
            break
        for s in range(k * S, (k + 1) * S):
            j = (s - D) // S  # the newest update whose command has arrived by step s
            integ.step(hover if j < 0 else cmds[j], 1)
    np.testing.assert_array_equal(traj.x, np.array(xs))


def test_zero_delay_and_hybrid_cable_leave_the_paper_step_bitwise(plant, gain):
    ref = _step(plant, 3.0)
    law = TrackingLaw(gain, LawConfig(plant.omega_max_rad_s))
    base = simulate(plant, law, ref, SimConfig(duration_s=3.0))
    hyb = simulate(plant, law, ref, SimConfig(duration_s=3.0, hybrid_cable=True, loop_delay_s=0.0))
    np.testing.assert_array_equal(base.x, hyb.x)
    np.testing.assert_array_equal(base.omega_applied, hyb.omega_applied)
    assert hyb.events == () and hyb.stopped == ""


def test_stop_ends_the_run_at_the_first_sample_it_names(plant, gain):
    ref = _step(plant, 3.0)
    law = TrackingLaw(gain, LawConfig(plant.omega_max_rad_s))
    full = simulate(plant, law, ref, SimConfig(duration_s=3.0))
    seen = []

    def stop(t_s, x, x_d):
        seen.append(t_s)
        return "far" if x[ZP] > 0.5 else None  # zP above half the step's climb

    cut = simulate(plant, law, ref, SimConfig(duration_s=3.0), stop=stop)
    k = int(np.flatnonzero(full.x[:, ZP] > 0.5)[0])
    assert cut.stopped == "far"
    assert len(cut.t_s) == k + 1 == len(seen)
    np.testing.assert_array_equal(cut.x, full.x[: k + 1])
    np.testing.assert_array_equal(cut.omega_cmd, full.omega_cmd[: k + 1])


def test_negative_delay_is_refused():
    with pytest.raises(SimConfigError, match="loop_delay_s"):
        SimConfig(loop_delay_s=-0.001)


def _assert_same(a, b):
    for name in ("t_s", "x", "x_d", "u_d", "omega_cmd", "omega_applied", "du", "ebar", "saturated"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.stopped == b.stopped and a.events == b.events


@pytest.mark.parametrize(
    "cfg",
    [
        SimConfig(duration_s=4.0),
        SimConfig(duration_s=4.0, hybrid_cable=True, motor_lag_s=0.03, loop_delay_s=0.007),
        SimConfig(duration_s=2.0, noise_std_rad_s=20.0, seed=3, loop_delay_s=0.004),
    ],
    ids=["paper", "lag-delay-hybrid", "noise"],
)
@pytest.mark.parametrize("kind", ["tracking", "augmented"])
def test_compiled_loop_is_the_python_loop_bitwise(plant, gain, cfg, kind):
    """The paper's TrackingLaw, and the robust mixed design's AugmentedLaw (its rotor
    observer and delay states): bitwise the Python loop's trajectory."""
    ref = _step(plant, cfg.duration_s)
    law = TrackingLaw(gain, LawConfig(plant.omega_max_rad_s))
    if kind == "augmented":
        from quadpayload.bridge.control.augmented_law import AugmentedLaw
        from quadpayload.bridge.control.flight_designs import make_flight_law, synthesize_named

        robust = synthesize_named("robust-mixed", plant.airframe)
        law = make_flight_law(robust, LawConfig(plant.omega_max_rad_s), plant.airframe,
                              prefilter=False)  # fmt: skip
        assert type(law) is AugmentedLaw
    env = Envelope(0.8, 3.0)
    x0 = ref.initial_state
    x0[ALPHA] += 0.1
    _assert_same(
        simulate_compiled(plant, law, ref, cfg, x0=x0, envelope=env),
        simulate(plant, law, ref, cfg, x0=x0, stop=env),
    )


def test_compiled_loop_stops_at_the_envelope_as_the_python_loop(plant, gain):
    ref = _step(plant, 3.0)
    law = TrackingLaw(gain, LawConfig(plant.omega_max_rad_s))
    env = Envelope(0.2, 3.0)  # the step tilts the quad beyond 0.2 rad
    fast = simulate_compiled(plant, law, ref, SimConfig(duration_s=3.0), envelope=env)
    assert fast.stopped == "tilt" and fast.t_s[-1] < 3.0
    _assert_same(fast, simulate(plant, law, ref, SimConfig(duration_s=3.0), stop=env))


def test_compiled_loop_hands_a_slackening_cable_to_the_hybrid_plant(plant, gain):
    """A cable thrown up by an initial swing of 1 rad goes slack: the compiled loop gives the
    run to the Python path, whose hybrid plant records the slack phase."""
    cfg = SimConfig(duration_s=2.0, hybrid_cable=True)
    ref = _step(plant, 2.0)
    law = TrackingLaw(gain, LawConfig(plant.omega_max_rad_s))
    x0 = ref.initial_state
    x0[ALPHA] += 1.0
    x0[DALPHA] = 8.0
    slow = simulate(plant, law, ref, cfg, x0=x0)
    assert any("slack" in e.kind for e in slow.events)
    _assert_same(simulate_compiled(plant, law, ref, cfg, x0=x0), slow)


def test_a_steady_wind_tilts_the_hovering_payloads_cable_by_its_drag(plant, gain):
    """Hover in a 4 m/s north wind with C_d A = 0.005 m^2: at rest the drag
    F = 0.5 rho CdA v^2 pushes the payload, the integrators hold it in place, and the cable
    leans by atan(F / (mP g)) towards the wind's downstream side."""
    from quadpayload.bridge.analysis.metrics import cable_angle
    from quadpayload.sim.plant.turbulence import AIR_DENSITY_KG_M3

    ref = StepReference(plant, target_m=(0.0, 0.0, 0.0), duration_s=15.0)
    cfg = SimConfig(duration_s=15.0, wind_mean_m_s=(4.0, 0.0, 0.0), payload_drag_m2=0.005)
    law = TrackingLaw(gain, LawConfig(plant.omega_max_rad_s))
    traj = simulate(plant, law, ref, cfg)
    af = plant.airframe
    force = 0.5 * AIR_DENSITY_KG_M3 * 0.005 * 4.0**2
    want = math.atan(force / (af.payload_mass_kg * af.gravity_m_s2))
    assert cable_angle(traj.x[-1:])[0] == pytest.approx(want, rel=0.02)
    assert np.linalg.norm(traj.position_m[-1]) < 0.01
    # Calm air is today's run, and a windy run is the Python loop's even when compiled.
    calm = simulate(plant, law, ref, SimConfig(duration_s=15.0))
    assert cable_angle(calm.x[-1:])[0] < 1e-6
    _assert_same(simulate_compiled(plant, law, ref, cfg), traj)


def test_gusts_are_seeded_and_move_the_payload(plant, gain):
    ref = StepReference(plant, target_m=(0.0, 0.0, 0.0), duration_s=5.0)
    law = TrackingLaw(gain, LawConfig(plant.omega_max_rad_s))

    def run(seed):
        cfg = SimConfig(duration_s=5.0, wind_mean_m_s=(3.0, 2.0, 0.0), wind_w20_m_s=7.7,
                        payload_drag_m2=0.005, seed=seed)  # fmt: skip
        return simulate(plant, law, ref, cfg)

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)
