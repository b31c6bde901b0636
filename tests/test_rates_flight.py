"""``fly --output rates`` and ``synth --plant rates``: the CLI, ArduPilot's edges, the flight."""

from __future__ import annotations

import struct
import subprocess
import threading

import numpy as np
from pymavlink import mavutil

from quadpayload.bridge.control.rates_synthesis import RatesDesign
from quadpayload.bridge.flight import connection as link
from quadpayload.bridge.flight.ardupilot import (
    COPTER_MODE_GUIDED_NOGPS,
    REFUSAL,
    decode_param_value_c_cast,
    thrust_is_thrust,
)
from tests.bridge_harness import ROOT, cli, free_udp_port

STEP = np.array([-1.0, 1.0, 1.0])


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


def test_ardupilot_float_cast_parameters_and_thrust_semantics():
    mav = mavutil.mavlink.MAVLink(None)
    msg = mav.param_value_encode(b"GUID_OPTIONS", 8.0, 6, 1, 0)
    msg.pack(mav)
    # ArduPilot's INT32 8 is the float 8.0; read byte-wise (PX4's way) it would be 1.1e-44.
    assert decode_param_value_c_cast(msg) == 8
    assert link.decode_param_value(msg) == struct.unpack("<i", struct.pack("<f", 8.0))[0]
    assert thrust_is_thrust(8) and not thrust_is_thrust(0)
