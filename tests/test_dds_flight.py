"""Two processes: ``quadpayload sim --lockstep --dds`` and ``quadpayload fly --transport dds``;
and the bridge against a vehicle that serves a stock PX4 parameter set (``--px4-params``)."""

from __future__ import annotations

import itertools
import json
import os
import signal

import numpy as np
import pytest

from quadpayload.bridge.flight.internals_log import read_internals
from tests.bridge_harness import ROOT, fly, free_udp_port, vehicle

pytest.importorskip("cyclonedds")

STEP = np.array([-1.0, 1.0, 1.0])
STOCK = ROOT / "tests" / "data" / "px4_stock_quad.params"
PAPER = ROOT / "firmware_params" / "quad_plus_paper.params"
_domains = itertools.count((os.getpid() % 50) * 4 + 21)


@pytest.fixture(scope="module")
def gains_cache(tmp_path_factory, airframe):
    """The mixed gains, synthesized once and cached for the bridge processes."""
    from quadpayload.bridge.flight.gains_cache import GainsCache

    d = tmp_path_factory.mktemp("gains")
    GainsCache(d).get("mixed", airframe)
    return d


@pytest.mark.slow
def test_lockstep_step_over_dds_actuator_motors_ends_within_2_cm(tmp_path, gains_cache):
    domain = str(next(_domains))
    port = free_udp_port()
    log_dir = tmp_path / "log"
    stats = tmp_path / "sim.json"
    with vehicle([port], "--lockstep", "--dds", "--dds-domain", domain, "--stats-json",
                 str(stats), log_path=tmp_path / "sim.log") as v:  # fmt: skip
        res = fly(port, log_dir, gains_cache, "--transport", "dds", "--output",
                  "actuator-motors", "--mission", "step", "--dds-domain", domain,
                  "--no-resynthesis", "--max-age", "2")  # fmt: skip
        v.proc.send_signal(signal.SIGINT)  # the vehicle writes its statistics as it stops
        v.proc.wait(timeout=20)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "mission complete" in res.stderr and "vehicle switched to HOLD" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    assert np.linalg.norm(pos[-1] - (pos[0] + STEP)) < 0.02
    np.testing.assert_allclose(np.diff(d["t_s"]), 0.004, atol=1e-9)
    # The motors went over DDS: the vehicle applied ActuatorMotors, not MAVLink commands.
    counters = json.loads(stats.read_text())
    assert counters["dds"]["actuator_motors"] >= len(d["t_s"])
    assert counters["dds"]["vehicle_commands"] >= 2  # OFFBOARD and the hand-back to HOLD
    assert counters["motor_messages"] == 0


def test_a_stock_px4_parameter_set_needs_the_airframe_file(tmp_path, gains_cache):
    port = free_udp_port()
    with vehicle([port], "--lockstep", "--px4-params", str(STOCK),
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, tmp_path / "log", gains_cache, "--no-resynthesis", timeout_s=60)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and "--airframe FILE" in lines[0] and "QP_MASS_QUAD" in lines[0]
    assert "Traceback" not in res.stderr


@pytest.mark.slow
def test_the_bridge_flies_a_stock_px4_parameter_set_with_its_airframe_file(tmp_path, gains_cache):
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], "--lockstep", "--px4-params", str(STOCK),
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, log_dir, gains_cache, "--airframe", str(PAPER), "--no-resynthesis",
                  "--max-age", "2")  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert "mission complete" in res.stderr
    # The vehicle served PX4's set (no QP_*): the tlog has its PARAM_VALUEs.
    assert "166 parameters" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, [0, 2, 4]]
    assert np.linalg.norm(pos[-1] - (pos[0] + STEP)) < 0.02
