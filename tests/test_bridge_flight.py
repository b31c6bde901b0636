"""The bridge against the simulated vehicle: two processes over loopback UDP.

The vehicle is ``quadpayload sim`` in its own process; the bridge is ``quadpayload fly`` in
another; the test reads what they leave behind (the bridge's logs, the .tlog).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from bridge.internals_log import read_events, read_internals
from bridge.runner import GainsCache
from tests.bridge_harness import fly, free_udp_port, mavlogdump, start_fly, vehicle

STEP = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def gains_cache(tmp_path_factory, airframe):
    """The mixed gains, synthesized once in this process and cached for the bridge."""
    d = tmp_path_factory.mktemp("gains")
    result, _ = GainsCache(d).get("mixed", airframe)
    return d, result


def _events(log_dir, name):
    return [e for e in read_events(log_dir / "events.jsonl") if e["event"] == name]


def _in_process(plant, K, x0, start, t_step_s, duration_s, omega_max):
    """The paper simulation of the same gains and reference, in this process."""
    from bridge.closed_loop import SimConfig, simulate
    from bridge.law import LawConfig, TrackingLaw
    from bridge.reference import StepReference

    ref = StepReference(plant, target_m=tuple(start + STEP), start_m=tuple(start),
                        t_step_s=t_step_s, duration_s=duration_s)  # fmt: skip
    law = TrackingLaw(K, LawConfig(omega_max_rad_s=omega_max))
    cfg = SimConfig(duration_s=duration_s, physics_rate_hz=1000.0, control_rate_hz=250.0)
    return simulate(plant, law, ref, cfg, x0=x0)


def test_lockstep_step_matches_the_in_process_simulation(tmp_path, gains_cache, plant, airframe):
    cache, result = gains_cache
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], "--lockstep", log_path=tmp_path / "sim.log"):
        res = fly(port, log_dir, cache, "--design", "mixed", "--no-resynthesis")
    assert res.returncode == 0, res.stderr
    assert "mission complete" in res.stderr and "vehicle switched to HOLD" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    start = pos[0]
    # payload ends within 2 cm of the target
    assert np.linalg.norm(pos[-1] - (start + STEP)) < 0.02
    # control steps are one lockstep period apart, in vehicle time
    np.testing.assert_allclose(np.diff(d["t_s"]), 0.004, atol=1e-9)
    sim = _in_process(plant, result.K, d["x"][0], start, 0.5, float(d["t_s"][-1]),
                      airframe.omega_max_rad_s)  # fmt: skip
    n = len(d["t_s"])
    assert len(sim.t_s) == n
    gap = np.linalg.norm(pos - sim.position_m, axis=1)
    assert gap.max() < 0.01, f"largest gap {gap.max():.4f} m at t = {d['t_s'][gap.argmax()]:.3f} s"
    # bumpless engagement: the first command is the hover command being applied before
    hover = airframe.hover_speed_rad_s
    np.testing.assert_allclose(d["omega"][0], hover, atol=0.5)
    summary_lines = mavlogdump(log_dir / "flight.tlog", "--types", "PAYLOAD_STATE")
    assert len(summary_lines) >= n


def test_vehicle_killed_mid_flight(tmp_path, gains_cache):
    cache, _ = gains_cache
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], log_path=tmp_path / "sim.log") as v:
        bridge = start_fly(port, log_dir, cache, "--design", "mixed", "--no-resynthesis")
        try:
            deadline = time.monotonic() + 60
            engaged = []
            while not engaged and time.monotonic() < deadline and bridge.poll() is None:
                time.sleep(0.2)
                if (log_dir / "events.jsonl").exists():
                    engaged = _events(log_dir, "engaged")
            assert engaged, "the bridge never engaged"
            time.sleep(1.0)
            t_kill = time.time()
            v.kill()
            out, err = bridge.communicate(timeout=20)
            t_exit = time.time()
        finally:
            if bridge.poll() is None:
                bridge.kill()
                bridge.communicate(timeout=10)
    assert bridge.returncode == 1
    (end,) = _events(log_dir, "end")
    assert end["reason"] == "stale telemetry"
    assert end["wall_time_s"] - t_kill <= 1.5
    assert t_exit - t_kill <= 5.0
    assert "stale telemetry" in err and "did not confirm HOLD" in err
    # the log is complete: every record reads back, the last one shortly before the kill
    lines = mavlogdump(log_dir / "flight.tlog")
    assert len(lines) > 500
    last_t = json.loads(mavlogdump(log_dir / "flight.tlog", "--format", "json")[-1])["meta"]
    assert last_t["timestamp"] >= t_kill - 0.1
    d = read_internals(log_dir / "internals.csv")
    assert len(d["t_s"]) > 200 and math.isfinite(d["t_s"][-1])
