"""The bridge against the simulated vehicle: two processes over loopback UDP.

The vehicle is ``quadpayload sim`` in its own process; the bridge is ``quadpayload fly`` in
another; the test reads what they leave behind (the bridge's logs, the .tlog).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import time

import numpy as np
import pytest

from quadpayload.bridge.flight.gains_cache import GainsCache
from quadpayload.bridge.flight.internals_log import read_events, read_internals
from tests.bridge_harness import cli, fly, free_udp_port, mavlogdump, start_fly, vehicle

STEP = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def gains_cache(tmp_path_factory, airframe):
    """The mixed gains, synthesized once in this process and cached for the bridge."""
    d = tmp_path_factory.mktemp("gains")
    result, _ = GainsCache(d).get("mixed", airframe)
    return d, result


def _events(log_dir, name):
    return [e for e in read_events(log_dir / "events.jsonl") if e["event"] == name]


def _why_not_engaged(bridge):
    if bridge.poll() is None:
        return "the bridge never engaged (still starting)"
    return f"the bridge ended before engaging: {bridge.stderr.read()[-2000:]}"


def _wait_engaged(bridge, log_dir, timeout_s: float, poll_s: float) -> None:
    """Wait until the bridge logs its ``engaged`` event; fail saying why if it does not."""
    deadline = time.monotonic() + timeout_s
    engaged = []
    while not engaged and time.monotonic() < deadline and bridge.poll() is None:
        time.sleep(poll_s)
        if (log_dir / "events.jsonl").exists():
            engaged = _events(log_dir, "engaged")
    assert engaged, _why_not_engaged(bridge)


def _in_process(plant, gains, x0, start, t_step_s, duration_s, omega_max):
    """The paper simulation of the same gains and reference, in this process."""
    from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
    from quadpayload.bridge.control.flight_designs import make_flight_law
    from quadpayload.bridge.control.law import LawConfig
    from quadpayload.bridge.control.reference import StepReference

    ref = StepReference(plant, target_m=tuple(start + STEP), start_m=tuple(start),
                        t_step_s=t_step_s, duration_s=duration_s)  # fmt: skip
    # the flight's own law: the gains behind the set-point prefilter (on by default)
    law = make_flight_law(gains, LawConfig(omega_max_rad_s=omega_max), plant.airframe)
    cfg = SimConfig(duration_s=duration_s, physics_rate_hz=1000.0, control_rate_hz=250.0)
    return simulate(plant, law, ref, cfg, x0=x0)


def _fly_lockstep(tmp_path, cache, *extra: str, realism: str = "nominal"):
    """Fly the mixed design's step against a lockstep vehicle; (result, log directory)."""
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], "--lockstep", "--realism", realism, log_path=tmp_path / "sim.log"):
        res = fly(port, log_dir, cache, "--design", "mixed", "--no-resynthesis", *extra)
    return res, log_dir


def test_lockstep_step_matches_the_in_process_simulation(tmp_path, gains_cache, plant, airframe):
    cache, result = gains_cache
    # The in-process simulation has exact states and ideal rotors: so must the vehicle.
    res, log_dir = _fly_lockstep(tmp_path, cache, "--max-age", "2", realism="ideal")
    assert res.returncode == 0, res.stderr
    assert "mission complete" in res.stderr and "vehicle switched to HOLD" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    start = pos[0]
    # payload ends within 2 cm of the target
    assert np.linalg.norm(pos[-1] - (start + STEP)) < 0.02
    # control steps are one lockstep period apart, in vehicle time
    np.testing.assert_allclose(np.diff(d["t_s"]), 0.004, atol=1e-9)
    sim = _in_process(plant, result, d["x"][0], start, 0.5, float(d["t_s"][-1]),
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


def _wait_rows(bridge, log_dir, rows: int, timeout_s: float) -> None:
    """Wait until internals.csv holds ``rows`` control steps (counted, not timed)."""
    deadline = time.monotonic() + timeout_s  # bounds a broken run; no speed goal
    path = log_dir / "internals.csv"
    while bridge.poll() is None and time.monotonic() < deadline:
        if path.exists() and path.read_text().count("\n") > rows:
            return
        time.sleep(0.05)
    raise AssertionError(f"no {rows} control steps: {_why_not_engaged(bridge)}")


def test_vehicle_killed_mid_flight(tmp_path, gains_cache):
    cache, _ = gains_cache
    port = free_udp_port()
    log_dir = tmp_path / "log"
    # lockstep: the flight (ideal, truth) is the same however loaded the machine; a real-time
    # mixed step can leave the envelope under load before the kill
    with vehicle([port], "--truth", "--realism", "ideal", "--lockstep",
                 log_path=tmp_path / "sim.log") as v:  # fmt: skip
        bridge = start_fly(port, log_dir, cache, "--design", "mixed", "--no-resynthesis",
                           "--state-source", "truth")  # fmt: skip
        try:
            _wait_engaged(bridge, log_dir, timeout_s=180, poll_s=0.2)
            _wait_rows(bridge, log_dir, 250, timeout_s=120)
            t_kill = time.time()
            v.kill()
            out, err = bridge.communicate(timeout=60)  # bounds a broken run; no speed goal
        finally:
            if bridge.poll() is None:
                bridge.kill()
                bridge.communicate(timeout=10)
    assert bridge.returncode == 1
    (engaged,) = _events(log_dir, "engaged")
    (end,) = _events(log_dir, "end")
    assert end["reason"] == "stale telemetry"
    # it stopped because of the kill, not before; how soon is the bridge's own --max-age
    # (0.25 s) on its clock: the message names every input older than that limit
    assert end["wall_time_s"] >= t_kill
    ages = [int(a) for a in re.findall(r"(\d+) ms old", err)]
    assert ages and all(a >= 250 for a in ages) and "limit 250 ms" in err
    assert "did not confirm HOLD" in err
    # the log is complete: every record reads back, and every control step's PAYLOAD_STATE
    # (each step answers one) is in it, up to the end
    d = read_internals(log_dir / "internals.csv")
    assert len(d["t_s"]) > 250 and math.isfinite(d["t_s"][-1])
    assert len(mavlogdump(log_dir / "flight.tlog", "--types", "PAYLOAD_STATE")) >= len(d["t_s"])
    meta = [json.loads(r)["meta"] for r in mavlogdump(log_dir / "flight.tlog", "--format", "json")]
    assert engaged["wall_time_s"] <= meta[-1]["timestamp"] <= end["wall_time_s"]


@pytest.mark.slow  # ~30 s of real-time flight
def test_real_time_step_at_250_hz_completes_with_latency_logged(tmp_path, gains_cache):
    """Completes in real time; latency is measured per step and logged. Its figures against
    the 1 ms / 5 ms goals are printed by benchmarks/bridge_latency.py (speed goals live in
    benchmarks, not in timed tests: they depend on the machine's load)."""
    cache, _ = gains_cache
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], "--realism", "ideal", log_path=tmp_path / "sim.log"):
        res = fly(port, log_dir, cache, "--design", "mixed", "--no-resynthesis", "--rate", "250",
                  "--rt-priority", "20")  # fmt: skip
    assert res.returncode == 0, res.stderr
    d = read_internals(log_dir / "internals.csv")
    assert d["t_s"][-1] >= 10.5
    # real time: the vehicle clock advances 4 ms per step on average (ticks may be late)
    assert np.median(np.diff(d["t_s"])) == pytest.approx(0.004, abs=1e-6)
    lat = d["latency_s"]
    assert np.all(np.isfinite(lat)) and np.all(lat > 0)
    summary = subprocess.run(cli("log", "summary", str(log_dir), "--json"), capture_output=True,
                             text=True, timeout=60, check=True)  # fmt: skip
    s = json.loads(summary.stdout)
    assert s["latency_median_ms"] == pytest.approx(np.median(lat) * 1e3)
    assert s["end_reason"] == "mission complete"


@pytest.mark.slow  # ~45 s: a 20 s mission plus the worker's preparation
def test_payload_mass_change_mid_flight_swaps_gains_bumplessly(tmp_path, gains_cache):
    from quadpayload.bridge.flight.connection import encode_param_value, open_link, wait_heartbeat

    cache, _ = gains_cache
    port, gcs_port = free_udp_port(), free_udp_port()
    log_dir = tmp_path / "log"
    gcs = open_link(f"udpin:127.0.0.1:{gcs_port}", source_system=250, source_component=190)
    try:
        mission = tmp_path / "long_step.json"
        mission.write_text(json.dumps({"kind": "step", "duration_s": 20.0}))
        with vehicle([port, gcs_port], "--realism", "ideal", "--lockstep",
                     log_path=tmp_path / "sim.log"):  # fmt: skip
            # lockstep: the loop and the re-synthesis share the CPU, not the vehicle's clock;
            # a generous --max-age keeps a loaded test machine from ending the flight early
            bridge = start_fly(port, log_dir, cache, "--design", "mixed", "--mission",
                               str(mission), "--max-age", "2.0")  # fmt: skip
            try:
                wait_heartbeat(gcs, 30)
                _wait_engaged(bridge, log_dir, timeout_s=90, poll_s=0.1)
                time.sleep(2.0)
                gcs.mav.param_set_send(1, 1, b"QP_MASS_PAY", encode_param_value(0.08, 9), 9)
                out, err = bridge.communicate(timeout=120)
            finally:
                if bridge.poll() is None:
                    bridge.kill()
                    bridge.communicate(timeout=10)
    finally:
        gcs.close()
    assert bridge.returncode == 0, err
    (changed,) = _events(log_dir, "param_changed")
    assert changed["name"] == "QP_MASS_PAY" and changed["value"] == pytest.approx(0.08)
    (swap,) = _events(log_dir, "gains_swapped")
    # the time it took is logged; the 2 s goal is checked by benchmarks/bridge_latency.py
    assert 0 < swap["took_s"] <= swap["wall_time_s"] - changed["wall_time_s"] + 0.05
    assert swap["t_s"] > changed["t_s"] and not swap["from_cache"]
    d = read_internals(log_dir / "internals.csv")
    k = int(np.argmax(d["gains"] == 1))
    assert k > 25, "the swap must happen mid-flight"
    steps = np.abs(np.diff(d["omega"], axis=0))  # steps[i] = |omega[i+1] - omega[i]|
    jump = steps[k - 1].max()
    normal = steps[k - 26 : k - 1].max()  # the 100 ms (25 steps) before the swap
    # 0.1 rad/s (1e-4 of the rotor range) is no bump: the settled loop varies by ~0.015.
    limit = max(normal, 0.1)
    assert jump <= limit, f"swap jump {jump:.3f} rad/s > {limit:.3f} rad/s"
    # The feed-forward follows the new airframe: once settled, the feedback K ebar (du) holds
    # nothing of the hover speeds' change (a stale u_d would leave it all in the integrators).
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe, read_params
    from quadpayload.sim.plant.model import Plant, hover

    params = read_params(DEFAULT_PARAMS_PATH).params
    old_u0 = hover(Plant.from_airframe(Airframe.from_params(params))).u0
    heavier = params.replace(QP_MASS_PAY=0.08)
    shift = np.abs(hover(Plant.from_airframe(Airframe.from_params(heavier))).u0 - old_u0).max()
    assert np.abs(d["du"][-1]).max() < 0.1 * shift, (d["du"][-1], shift)


@pytest.mark.slow  # 10 s to 4 min: the lockstep vehicle waits on UDP only (0.2 s) for CAN
def test_can_output_flies_the_lockstep_step_to_the_same_result(tmp_path, gains_cache, plant,
                                                               airframe):  # fmt: skip
    """Motor commands over DroneCAN (esc.RawCommand on python-can's virtual bus).

    python-can's virtual bus joins buses of one process only, so here the vehicle runtime
    runs in a thread of the test process (telemetry still over loopback UDP); between
    processes the same code runs on SocketCAN (docs/bridge.md).
    """
    import threading

    from quadpayload.bridge.flight.config import FlightConfig
    from quadpayload.bridge.flight.flight import Flight
    from quadpayload.bridge.flight.mission import MissionSpec
    from quadpayload.bridge.flight.outputs_can import CanMotorOutput
    from quadpayload.bridge.flight.session import connect
    from quadpayload.sim.vehicle.flight_controller import Spawn
    from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime

    cache, result = gains_cache
    port = free_udp_port()
    channel = f"qp-bridge-test-{port}"
    log_dir = tmp_path / "log"
    # Compared with the MAVLink flight of the ideal vehicle: ideal here too.
    veh = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{port}",), lockstep=True,
                                       can_interface="virtual", can_channel=channel,
                                       spawn=Spawn(kind="hover"), realism="ideal",
                                       truth=True))  # fmt: skip
    thread = threading.Thread(target=veh.run, daemon=True)
    thread.start()
    try:
        session = connect(f"udpin:127.0.0.1:{port}", 250.0, 30.0, log_dir)
        gains, cached = GainsCache(cache).get("mixed", session.airframe)
        assert cached
        out = CanMotorOutput("virtual", channel, 1, airframe=session.airframe)
        try:
            flight = Flight(session.conn, session.params, gains, MissionSpec(),
                                   out, FlightConfig(max_age_s=2.0), log_dir,
                                   resynthesize=False)  # fmt: skip
            outcome = flight.run()
        finally:
            out.close()
            session.tlog.close()
            session.conn.close()
    finally:
        veh.stop()
        thread.join(timeout=30)
    assert outcome.ok, outcome.message
    assert veh.counters["motor_messages"] >= outcome.steps
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    assert np.linalg.norm(pos[-1] - (pos[0] + STEP)) < 0.02
    sim = _in_process(plant, result, d["x"][0], pos[0], 0.5, float(d["t_s"][-1]),
                      airframe.omega_max_rad_s)  # fmt: skip
    gap = np.linalg.norm(pos - sim.position_m, axis=1)
    # CAN carries int14 commands (u quantized to 1/8191): more than float32, still < 1 cm
    assert gap.max() < 0.01, f"largest gap {gap.max():.4f} m"


def test_ctrl_c_hands_back_to_hold_and_says_so(tmp_path, gains_cache):
    import signal

    from quadpayload.bridge.flight.connection import mode_name, open_link, wait_heartbeat

    cache, _ = gains_cache
    port, gcs_port = free_udp_port(), free_udp_port()
    log_dir = tmp_path / "log"
    gcs = open_link(f"udpin:127.0.0.1:{gcs_port}", source_system=250, source_component=190)
    try:
        # ideal: the mixed design has no margin for the nominal rotors' 30 ms lag, and would
        # hit the tilt limit before the Ctrl-C
        with vehicle([port, gcs_port], "--truth", "--realism", "ideal",
                     log_path=tmp_path / "sim.log"):  # fmt: skip
            bridge = start_fly(port, log_dir, cache, "--design", "mixed", "--no-resynthesis",
                               "--state-source", "truth")  # fmt: skip
            try:
                _wait_engaged(bridge, log_dir, timeout_s=180, poll_s=0.2)
                _wait_rows(bridge, log_dir, 100, timeout_s=120)  # flying: steps, not seconds
                bridge.send_signal(signal.SIGINT)
                out, err = bridge.communicate(timeout=20)
            finally:
                if bridge.poll() is None:
                    bridge.kill()
                    bridge.communicate(timeout=10)
            # the vehicle's own heartbeat, on the ground station's link, says HOLD
            hb = None
            for _ in range(5):
                hb = wait_heartbeat(gcs, timeout_s=5)
                if mode_name(hb) == "hold":
                    break
            assert mode_name(hb) == "hold"
    finally:
        gcs.close()
    assert bridge.returncode == 130
    assert "interrupted (Ctrl-C); vehicle switched to HOLD" in err
    (end,) = _events(log_dir, "end")
    assert end["reason"] == "interrupted" and end["handed_back"]


@pytest.mark.slow  # ~40 s: two short flights
def test_signed_link_flies_and_an_unsigned_bridge_is_refused(tmp_path, gains_cache):
    cache, _ = gains_cache
    key = tmp_path / "key.txt"
    key.write_text("the same passphrase on both sides\n")
    key.chmod(0o600)
    mission = tmp_path / "short.json"
    mission.write_text(json.dumps({"kind": "step", "offset_m": [0, 0, 0.5], "duration_s": 2}))
    # The raw 2 s step (no set-point prefilter, which would still be on its way at the end).
    common = ("--design", "mixed", "--no-resynthesis", "--no-prefilter", "--mission", str(mission))
    port = free_udp_port()
    with vehicle([port], "--realism", "ideal", "--lockstep", "--signing-key", str(key),
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        signed = fly(port, tmp_path / "signed", cache, *common, "--signing-key", str(key))
        unsigned = fly(port, tmp_path / "unsigned", cache, *common, timeout_s=120)
    assert signed.returncode == 0, signed.stderr
    assert "mission complete" in signed.stderr
    # without the key its commands (and its PARAM_REQUEST_LIST) are refused: it cannot start
    assert unsigned.returncode == 2
    assert "parameters incomplete" in unsigned.stderr or "refused" in unsigned.stderr


def test_a_flight_leaving_the_safety_envelope_is_handed_back_not_completed(tmp_path, gains_cache):
    # The step starts 1.7 m from its target: with a 0.5 m envelope the bridge must stop at
    # once, hand back to HOLD and fail, never report "mission complete".
    cache, _ = gains_cache
    res, log_dir = _fly_lockstep(tmp_path, cache, "--max-error", "0.5", "--max-age", "2.0")
    assert res.returncode != 0, res.stderr[-500:]
    assert "safety limit" in res.stderr or "beyond the 0.5 m limit" in res.stderr, res.stderr
    assert "mission complete" not in res.stderr
    (end,) = _events(log_dir, "end")
    assert end["reason"] == "safety limit" and end["handed_back"]


def test_a_mission_ending_beyond_the_arrival_tolerance_is_off_target_not_complete(
    tmp_path, gains_cache
):
    # The lockstep step ends about 9 mm from its target: a 1 mm tolerance must fail it.
    cache, _ = gains_cache
    res, log_dir = _fly_lockstep(
        tmp_path, cache, "--arrival-tolerance", "0.001", "--max-age", "2.0"
    )
    assert res.returncode == 1, res.stderr[-500:]
    assert "arrival tolerance 0.001 m" in res.stderr and "mission complete" not in res.stderr
    (end,) = _events(log_dir, "end")
    assert end["reason"] == "off target" and end["handed_back"]


def test_the_safety_envelope_is_validated():
    from quadpayload.bridge.flight.config import FlightConfig, FlightError

    with pytest.raises(FlightError, match="max-tilt"):
        FlightConfig(max_tilt_rad=2.0)
    with pytest.raises(FlightError, match="max-error"):
        FlightConfig(max_error_m=float("nan"))
    with pytest.raises(FlightError, match="arrival-tolerance"):
        FlightConfig(arrival_tolerance_m=0.0)
