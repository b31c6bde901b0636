"""The lockstep step test flown with the motor commands on CAN: two processes, three links.

The vehicle is ``quadpayload sim --lockstep --can-interface qp_udp`` in its own process; the
bridge is ``quadpayload fly --output can --can-interface qp_udp`` in another. Telemetry and
the mode commands travel over MAVLink (loopback UDP), the motor commands as DroneCAN
esc.RawCommand over the ``qp_udp`` interface (:mod:`quadpayload.sim.wire.can_udp`, loopback UDP
too).
"""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.can_probe import free_port_range, lockstep_steps_on_can_commands
from quadpayload.bridge.flight.gains_cache import GainsCache
from quadpayload.bridge.flight.internals_log import read_internals
from tests.bridge_harness import fly, free_udp_port, mavlogdump, vehicle

PERIOD_S = 0.004
STEP = np.array([-1.0, 1.0, 1.0])  # the step mission's move, m (NWU)


def in_process(plant, gains, x0, start, duration_s, omega_max):
    """The paper simulation of the same gains and step, in this process (float commands)."""
    from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
    from quadpayload.bridge.control.flight_designs import make_flight_law
    from quadpayload.bridge.control.law import LawConfig
    from quadpayload.bridge.control.reference import StepReference

    ref = StepReference(plant, target_m=tuple(start + STEP), start_m=tuple(start),
                        t_step_s=0.5, duration_s=duration_s)  # fmt: skip
    # the flight's own law: the gains behind the set-point prefilter (on by default)
    law = make_flight_law(gains, LawConfig(omega_max_rad_s=omega_max), plant.airframe)
    cfg = SimConfig(duration_s=duration_s, physics_rate_hz=1000.0, control_rate_hz=250.0)
    return simulate(plant, law, ref, cfg, x0=x0)


@pytest.fixture
def can_channel() -> str:
    base = free_port_range(2)
    return f"127.0.0.1:{base}-{base + 1}"


def test_each_can_command_advances_the_lockstep_vehicle_by_one_period(can_channel, tmp_path):
    advances, _ = lockstep_steps_on_can_commands(can_channel, tmp_path)
    np.testing.assert_allclose(advances, PERIOD_S, atol=1e-9)


def test_can_lockstep_step_matches_the_in_process_simulation(
    request, can_channel, tmp_path, plant, airframe
):
    cache, result = request.getfixturevalue("gains_cache")
    port = free_udp_port()
    log_dir = tmp_path / "log"
    # Compared with the in-process simulation (exact states, ideal rotors): the ideal vehicle,
    # and the bridge on the truth (--truth, --state-source truth).
    with vehicle([port], "--lockstep", "--realism", "ideal", "--truth", "--can-interface",
                 "qp_udp", "--can-channel", can_channel,
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        # --max-age: staleness is wall-clock time, which a loaded 2-core box stretches
        # without changing a lockstep trajectory.
        res = fly(port, log_dir, cache, "--design", "mixed", "--no-resynthesis", "--output", "can",
                  "--can-interface", "qp_udp", "--can-channel", can_channel,
                  "--max-age", "1.0", "--state-source", "truth")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "mission complete" in res.stderr and "vehicle switched to HOLD" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    start = pos[0]
    assert np.linalg.norm(pos[-1] - (start + STEP)) < 0.02  # within 2 cm of the target
    np.testing.assert_allclose(np.diff(d["t_s"]), PERIOD_S, atol=1e-9)
    sim = in_process(plant, result, d["x"][0], start, float(d["t_s"][-1]),
                     airframe.omega_max_rad_s)  # fmt: skip
    n = len(d["t_s"])
    assert len(sim.t_s) == n
    gap = np.linalg.norm(pos - sim.position_m, axis=1)
    # The RawCommand's 14 bits (1/8191 of full scale) are the only difference from the
    # MAVLink path's float commands.
    assert gap.max() < 0.01, f"largest gap {gap.max():.4f} m at t = {d['t_s'][gap.argmax()]:.3f} s"
    np.testing.assert_allclose(d["omega"][0], airframe.hover_speed_rad_s, atol=0.5)
    # The motors really were driven over CAN: no MAVLink motor command left the bridge (and
    # without commands the vehicle would have left OFFBOARD on its offboard-loss failsafe).
    assert mavlogdump(log_dir / "flight.tlog", "--types", "SET_ACTUATOR_CONTROL_TARGET") == []


@pytest.mark.slow
def test_real_time_step_over_can_reaches_the_target(can_channel, tmp_path, gains_cache, plant,
                                                    airframe):  # fmt: skip
    """In real time the vehicle polls its CAN bus every 1 ms physics tick, so this flies now.

    Slow, and sensitive to load: at a load average of 7-8 on this 2-core box this run
    (3 of 3) and the same run with MAVLink motor commands (1 of 2) ended on the bridge's
    250 ms staleness limit, the vehicle's real-time loop starved; at a load of ~5 it passed."""
    cache, result = gains_cache
    port = free_udp_port()
    log_dir = tmp_path / "log"
    # On the truth: compared with the in-process simulation at the vehicle's own stamps.
    with vehicle([port], "--realism", "ideal", "--truth", "--can-interface", "qp_udp",
                 "--can-channel", can_channel, log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, log_dir, cache, "--design", "mixed", "--no-resynthesis", "--output", "can",
                  "--can-interface", "qp_udp", "--can-channel", can_channel,
                  "--state-source", "truth")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "mission complete" in res.stderr and "vehicle switched to HOLD" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    assert np.linalg.norm(pos[-1] - (pos[0] + STEP)) < 0.02
    # against the in-process simulation at the same vehicle times: real time adds at most
    # a physics tick of command delay (and late ticks under load)
    sim = in_process(plant, result, d["x"][0], pos[0], float(d["t_s"][-1] - d["t_s"][0]),
                     airframe.omega_max_rad_s)  # fmt: skip
    k = np.clip(np.searchsorted(sim.t_s, d["t_s"] - d["t_s"][0] - 1e-9), 0, len(sim.t_s) - 1)
    gap = np.linalg.norm(pos - sim.position_m[k], axis=1)
    assert gap.max() < 0.01, f"largest gap {gap.max():.4f} m at t = {d['t_s'][gap.argmax()]:.3f} s"
    assert mavlogdump(log_dir / "flight.tlog", "--types", "SET_ACTUATOR_CONTROL_TARGET") == []


@pytest.fixture(scope="module")
def gains_cache(tmp_path_factory, airframe):
    """The mixed gains, synthesized once in this process and cached for the bridge."""
    d = tmp_path_factory.mktemp("gains")
    result, _ = GainsCache(d).get("mixed", airframe)
    return d, result
