"""Two processes: ``quadpayload sim --lockstep --dds`` and ``quadpayload fly --transport dds``;
and the bridge against a vehicle that serves a stock PX4 parameter set (``--px4-params``)."""

from __future__ import annotations

import json
import signal
import subprocess

import numpy as np
import pytest

from quadpayload.bridge.flight.internals_log import read_internals
from tests.bridge_harness import ROOT, cli, fly, free_udp_port, mavlogdump, vehicle
from tests.px4_msg_types import next_domain

pytest.importorskip("cyclonedds")

STEP = np.array([-1.0, 1.0, 1.0])
STOCK = ROOT / "tests" / "data" / "px4_stock_quad.params"
PAPER = ROOT / "firmware_params" / "quad_plus_paper.params"
#: A loaded machine (2 cores, several agents) can take more than 10 s to start a vehicle.
_PATIENT = ("--heartbeat-timeout", "60")


@pytest.fixture(scope="module")
def gains_cache(tmp_path_factory, airframe):
    """The mixed gains, synthesized once and cached for the bridge processes."""
    from quadpayload.bridge.flight.gains_cache import GainsCache

    d = tmp_path_factory.mktemp("gains")
    GainsCache(d).get("mixed", airframe)
    return d


def _summary(log_dir, truth) -> dict:
    res = subprocess.run(cli("log", "summary", str(log_dir), "--truth", str(truth), "--json"),
                         capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.mark.slow
@pytest.mark.parametrize("output", ["actuator-motors", "thrust-torque"])
@pytest.mark.parametrize(("realism", "tolerance_m"), [("ideal", 0.02), ("nominal", 0.03)])
def test_lockstep_step_over_dds_on_the_estimate_ends_on_target(tmp_path, gains_cache, output,
                                                               realism, tolerance_m):  # fmt: skip
    """All over DDS but the cable sensor: the estimator fuses VehicleOdometry, SensorCombined
    and EscStatus; the step ends within 2 cm (ideal) or 3 cm (nominal) of the target, judged
    on the truth in the vehicle's own log."""
    domain = str(next_domain())
    port = free_udp_port()
    log_dir, truth, stats = tmp_path / "log", tmp_path / "vehicle.tlog", tmp_path / "sim.json"
    lag = ("--motor-lag", "0.03") if realism == "nominal" else ()  # the nominal rotors' lag
    with vehicle([port], "--lockstep", "--realism", realism, "--dds", "--dds-domain", domain,
                 "--stats-json", str(stats), "--log", str(truth),
                 log_path=tmp_path / "sim.log") as v:  # fmt: skip
        res = fly(port, log_dir, gains_cache, "--transport", "dds", "--output", output,
                  "--mission", "step", "--dds-domain", domain, "--no-resynthesis",
                  "--max-age", "2", "--state-source", "estimate", "--cable-sensor", "mavlink",
                  *lag, *_PATIENT)  # fmt: skip
        v.proc.send_signal(signal.SIGINT)  # the vehicle writes its statistics as it stops
        v.proc.wait(timeout=20)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "mission complete" in res.stderr and "vehicle switched to HOLD" in res.stderr
    assert "state over DDS" in res.stderr
    s = _summary(log_dir, truth)
    assert s["state_source"] == "estimate"
    assert s["final_error_m"] <= tolerance_m  # the true payload
    assert s["estimation"]["payload_position_rms_m"] <= 0.01
    d = read_internals(log_dir / "internals.csv")
    np.testing.assert_allclose(np.diff(d["t_s"]), 0.004, atol=1e-9)
    # The state came over DDS: the vehicle's MAVLink copies were turned off on the bridge's
    # link (a few ATTITUDE may precede that); the motors went over DDS.
    attitudes = mavlogdump(log_dir / "flight.tlog", "--types", "ATTITUDE")
    assert len(attitudes) < 50, len(attitudes)
    counters = json.loads(stats.read_text())
    topic = "actuator_motors" if output == "actuator-motors" else "torque_setpoints"
    assert counters["dds"][topic] >= len(d["t_s"])
    assert 0 < counters["motor_messages"] <= counters["dds"][topic]


@pytest.mark.slow
def test_lockstep_step_with_dds_commands_and_the_truth_over_mavlink(tmp_path, gains_cache):
    """``--state-source truth``: PAYLOAD_STATE over MAVLink, the commands over DDS."""
    domain = str(next_domain())
    port = free_udp_port()
    log_dir = tmp_path / "log"
    stats = tmp_path / "sim.json"
    with vehicle([port], "--lockstep", "--realism", "ideal", "--dds", "--dds-domain", domain,
                 "--stats-json", str(stats), log_path=tmp_path / "sim.log") as v:  # fmt: skip
        res = fly(port, log_dir, gains_cache, "--transport", "dds", "--output",
                  "actuator-motors", "--mission", "step", "--dds-domain", domain,
                  "--no-resynthesis", "--max-age", "2", "--state-source", "truth",
                  *_PATIENT)  # fmt: skip
        v.proc.send_signal(signal.SIGINT)
        v.proc.wait(timeout=20)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "mission complete" in res.stderr and "state over DDS" not in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    assert np.linalg.norm(pos[-1] - (pos[0] + STEP)) < 0.02
    counters = json.loads(stats.read_text())
    assert counters["dds"]["actuator_motors"] >= len(d["t_s"])
    assert counters["dds"]["vehicle_commands"] >= 2  # OFFBOARD and the hand-back to HOLD
    assert 0 < counters["motor_messages"] <= counters["dds"]["actuator_motors"]


def test_a_stock_px4_parameter_set_needs_the_airframe_file(tmp_path, gains_cache):
    port = free_udp_port()
    with vehicle([port], "--lockstep", "--px4-params", str(STOCK),
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, tmp_path / "log", gains_cache, "--no-resynthesis", *_PATIENT, timeout_s=120)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and "--airframe FILE" in lines[0] and "QP_MASS_QUAD" in lines[0]
    assert "Traceback" not in res.stderr


@pytest.mark.slow
def test_the_bridge_flies_a_stock_px4_parameter_set_with_its_airframe_file(tmp_path, gains_cache):
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], "--lockstep", "--realism", "ideal", "--px4-params", str(STOCK),
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, log_dir, gains_cache, "--airframe", str(PAPER), "--no-resynthesis",
                  "--max-age", "2", *_PATIENT)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert "mission complete" in res.stderr
    # The vehicle served PX4's set (no QP_*): the tlog has its PARAM_VALUEs.
    assert "166 parameters" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    assert np.linalg.norm(pos[-1] - (pos[0] + STEP)) < 0.02


def test_actuator_motors_output_needs_the_dds_transport():
    res = subprocess.run(cli("fly", "--output", "actuator-motors"), capture_output=True,
                         text=True, timeout=60, cwd=ROOT)  # fmt: skip
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "--transport dds" in lines[0], res.stderr


def test_a_broken_px4_parameter_dump_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "px4.params"
    bad.write_text("1\t1\tCOM_OF_LOSS_T\tfast\t9\n")
    res = subprocess.run(cli("sim", "--px4-params", str(bad), "--duration", "0.1", "--link",
                             f"udpout:127.0.0.1:{free_udp_port()}"),
                         capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "px4.params:1" in lines[0] and "COM_OF_LOSS_T" in lines[0]
