"""``fly --output rates`` and ``synth --plant rates``: the CLI, ArduPilot's edges, the flight."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import threading

import numpy as np
import pytest
from pymavlink import mavutil

from quadpayload.bridge.control.rates_synthesis import RatesDesign
from quadpayload.bridge.flight import connection as link
from quadpayload.bridge.flight.ardupilot import (
    COPTER_MODE_GUIDED_NOGPS,
    REFUSAL,
    decode_param_value_c_cast,
    thrust_is_thrust,
)
from quadpayload.bridge.flight.internals_log import read_internals
from quadpayload.sim.plant.state import PAYLOAD_POSITION
from tests.bridge_harness import ROOT, cli, fly, free_udp_port, vehicle

STEP = np.array([-1.0, 1.0, 1.0])


#: Main's nominal vehicle since 13:50 UTC 2026-12-17 (the quad-drag and physics commits
#: 3374353..6008842 merged from sensing): the mixed star at nominal realism measured 9.15 cm
#: RMS on the truth and 7.5 (motors) / 8.6 cm (rates) on the estimate, 1.37 / 1.33 cm before;
#: the rates step settled in 5.52 s (1.36 x the motor-level 4.07 s; 4.85 s before).
def test_synth_plant_rates_writes_a_certified_gains_file(tmp_path, airframe):
    out = tmp_path / "rates.json"
    res = subprocess.run(cli("synth", "--plant", "rates", "--design", "lqr", "-o", str(out)),
                         capture_output=True, text=True, timeout=300, cwd=ROOT)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "certified: closed loop stable" in res.stdout
    rd = RatesDesign.load(out, airframe)  # re-certifies
    assert rd.design == "lqr" and rd.certificate["abscissa"] < 0
    bad = subprocess.run(cli("synth", "--plant", "rates", "--design", "lqr", "--motor-tau", "-1"),
                         capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "--motor-tau" in bad.stderr


def _fake_ardupilot(port: int, stop: threading.Event) -> None:
    """An ArduCopter heartbeat (autopilot 3, GUIDED_NOGPS) sent to ``port`` until stopped."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                      source_component=1)  # fmt: skip
    try:
        while not stop.is_set():
            conn.mav.heartbeat_send(2, 3, 1, COPTER_MODE_GUIDED_NOGPS, 4)  # QUADROTOR, APM
            stop.wait(0.1)
    finally:
        conn.close()


def test_ardupilot_vehicle_is_refused_with_one_line(tmp_path):
    port = free_udp_port()
    stop = threading.Event()
    t = threading.Thread(target=_fake_ardupilot, args=(port, stop), daemon=True)
    t.start()
    try:
        res = subprocess.run(
            cli("fly", "--connect", f"udpin:127.0.0.1:{port}", "--output", "rates",
                "--heartbeat-timeout", "10", "--gains-cache", str(tmp_path)),
            capture_output=True, text=True, timeout=120, cwd=ROOT,
        )  # fmt: skip
    finally:
        stop.set()
        t.join(5)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines()[-1].endswith(REFUSAL)
    assert "fetching parameters" not in res.stderr  # refused before asking anything


def test_fly_rates_refuses_what_it_does_not_fly_with_one_line(tmp_path):
    port = free_udp_port()  # nothing listens: the refusals come before any connection
    for extra, why in ((("--transport", "dds"), "--transport dds"),):
        res = subprocess.run(
            cli("fly", "--connect", f"udpin:127.0.0.1:{port}", "--output", "rates", *extra,
                "--heartbeat-timeout", "1", "--gains-cache", str(tmp_path)),
            capture_output=True, text=True, timeout=120, cwd=ROOT,
        )  # fmt: skip
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and why in res.stderr


def test_ardupilot_float_cast_parameters_and_thrust_semantics():
    mav = mavutil.mavlink.MAVLink(None)
    msg = mav.param_value_encode(b"GUID_OPTIONS", 8.0, 6, 1, 0)
    msg.pack(mav)
    # ArduPilot's INT32 8 is the float 8.0; read byte-wise (PX4's way) it would be 1.1e-44.
    assert decode_param_value_c_cast(msg) == 8
    assert link.decode_param_value(msg) == struct.unpack("<i", struct.pack("<f", 8.0))[0]
    assert thrust_is_thrust(8) and not thrust_is_thrust(0)


def _summary(log_dir, truth):
    res = subprocess.run(cli("log", "summary", str(log_dir), "--truth", str(truth), "--json"),
                         capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _fly_rates(tmp_path, realism, mission, timeout_s=300):
    """``fly --output rates`` on the estimate (the default) against a lockstep vehicle at
    ``realism``, the vehicle's own .tlog holding the truth; (result, log dir, summary)."""
    port = free_udp_port()
    log_dir, truth = tmp_path / "log", tmp_path / "vehicle.tlog"
    with vehicle([port], "--lockstep", "--realism", realism, "--log", str(truth),
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, log_dir, tmp_path / "cache", "--output", "rates", "--design", "mixed",
                  "--mission", mission, "--max-age", "2", timeout_s=timeout_s)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "mission complete" in res.stderr
    return res, log_dir, _summary(log_dir, truth)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("realism", "tolerance_m"),
    [("nominal", 0.03), ("ideal", 0.02)],
)  # fmt: skip
def test_two_process_rates_step_on_the_estimate_ends_on_target(tmp_path, plant, airframe,
                                                               realism, tolerance_m):  # fmt: skip
    """``sim --lockstep`` and ``fly --output rates --mission step``: the paper's step flown
    with body-rate setpoints through the vehicle's PX4 rate loop, on the estimator (which
    predicts with the ESCs' measured speeds); the oracle is the vehicle's truth."""
    from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
    from quadpayload.bridge.analysis.metrics import settling_time
    from quadpayload.bridge.control.law import LawConfig, TrackingLaw
    from quadpayload.bridge.control.reference import StepReference
    from quadpayload.bridge.control.synthesis import synthesize

    res, log_dir, s = _fly_rates(tmp_path, realism, "step")
    assert "rotor speeds: ESC_STATUS alone" in res.stderr
    assert "vehicle switched to HOLD" in res.stderr
    outcome = json.loads((log_dir / "outcome.json").read_text())
    assert outcome["output"] == "rates" and outcome["handed_back"]
    assert s["state_source"] == "estimate"
    assert s["final_error_m"] < tolerance_m, f"ended {100 * s['final_error_m']:.1f} cm off"
    # Settling (5 % of the step, the true payload, from the engagement) within 30 % of the
    # motor-level mixed design's (in-process, exact state).
    d = read_internals(log_dir / "internals.csv")
    t_end = float(d["t_s"][-1] - d["t_s"][0])
    step_at = 0.5
    gain = synthesize("mixed", airframe)
    law = TrackingLaw(gain.K, LawConfig(omega_max_rad_s=airframe.omega_max_rad_s))
    ref = StepReference(plant, target_m=tuple(STEP), start_m=(0.0, 0.0, 0.0),
                        t_step_s=step_at, duration_s=t_end)  # fmt: skip
    sim = simulate(plant, law, ref, SimConfig(duration_s=t_end))
    st = np.asarray(sim.t_s)
    e_m = np.linalg.norm(np.asarray(sim.position_m) - STEP, axis=1)
    ts_motor = settling_time(st, e_m, 0.05 * math.sqrt(3))
    ts_rates = s["settling_time_s"]
    assert ts_rates <= 1.3 * ts_motor, f"settled in {ts_rates:.2f} s vs {ts_motor:.2f} s"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("realism", "tolerance_m"),
    [("nominal", 0.03), ("ideal", 0.02)],
)  # fmt: skip
def test_two_process_rates_star_on_the_estimate_tracks_within_tolerance(tmp_path, realism,
                                                                         tolerance_m):  # fmt: skip
    """The star flown with body-rate setpoints on the estimator: RMS of the true payload's
    error within 3 cm at nominal realism, 2 cm at ideal."""
    _, _, s = _fly_rates(tmp_path, realism, "star", timeout_s=600)
    assert s["rms_error_m"] < tolerance_m, f"tracking error {100 * s['rms_error_m']:.2f} cm RMS"


@pytest.mark.slow
def test_two_process_rates_step_on_the_truth_ends_on_target(tmp_path):
    """The same step on the truth (``sim --truth``, ``fly --state-source truth``)."""
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], "--lockstep", "--truth", log_path=tmp_path / "sim.log"):
        res = fly(port, log_dir, tmp_path / "cache", "--output", "rates", "--design", "mixed",
                  "--mission", "step", "--max-age", "2", "--state-source", "truth")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "mission complete" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, PAYLOAD_POSITION]
    final = float(np.linalg.norm(pos[-1] - (pos[0] + STEP)))
    assert final < 0.03, f"ended {100 * final:.1f} cm from the target"
