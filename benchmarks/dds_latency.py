"""Loop latency over PX4's DDS interface beside MAVLink (two processes, loopback).

A lockstep vehicle (``quadpayload sim --lockstep``, default realism, with ``--dds`` for the
DDS run) and the bridge (``quadpayload fly --state-source estimate``) fly the step; the
vehicle measures, for every step, the wall time from its telemetry of that step leaving to
the motor command answering it arriving. MAVLink: ATTITUDE / LOCAL_POSITION_NED / HIGHRES_IMU
/ ESC_STATUS in, SET_ACTUATOR_CONTROL_TARGET out; DDS: VehicleOdometry / SensorCombined /
EscStatus / VehicleStatus in, OffboardControlMode + ActuatorMotors out (the cable sensor's
CABLE_SENSOR is MAVLink in both). Prints median and p99 per transport with the load average,
and the bridge's own compute latency (telemetry arrival to command sent, ``internals.csv``).

Usage::

    .venv/bin/python benchmarks/dds_latency.py [--cpu 1] [--runs 1]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._support import cli, free_udp_port, stop_process  # noqa: E402
from quadpayload.bridge.flight.internals_log import read_internals  # noqa: E402


def run_once(transport: str, work: Path, domain: int, cpu: str | None) -> dict:
    port = free_udp_port()
    stats = work / f"{transport}-sim.json"
    log_dir = work / f"{transport}-log"
    pin = ["--cpu", cpu] if cpu else []
    dds_sim = ["--dds", "--dds-domain", str(domain)] if transport == "dds" else []
    dds_fly = (["--transport", "dds", "--output", "actuator-motors", "--dds-domain", str(domain)]
               if transport == "dds" else [])  # fmt: skip
    sim = subprocess.Popen(
        cli("sim", "--spawn", "hover", "--lockstep", "--link", f"udpout:127.0.0.1:{port}",
            "--stats-json", str(stats), *dds_sim, *pin),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT,
    )  # fmt: skip
    try:
        res = subprocess.run(
            cli("fly", "--connect", f"udpin:127.0.0.1:{port}", "--mission", "step",
                "--no-resynthesis", "--max-age", "2", "--heartbeat-timeout", "60", "--log",
                str(log_dir), "--state-source", "estimate", "--cable-sensor", "mavlink",
                "--motor-lag", "0.03", *dds_fly, *pin),
            capture_output=True, text=True, timeout=300, cwd=ROOT,
        )  # fmt: skip
        sim.send_signal(signal.SIGINT)
        sim.wait(timeout=20)
    finally:
        stop_process(sim)
    if res.returncode != 0:
        raise SystemExit(f"{transport} flight failed: {res.stderr[-800:]}")
    reply = json.loads(stats.read_text())["reply_latency_s"]
    bridge = read_internals(log_dir / "internals.csv")["latency_s"]
    return {"reply": reply, "bridge_median": float(np.median(bridge)),
            "bridge_p99": float(np.percentile(bridge, 99))}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cpu", help="pin vehicle and bridge to these CPUs (e.g. 1)")
    ap.add_argument("--domain", type=int, default=99, help="DDS domain (default 99)")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as tmp:
        for transport in ("mavlink", "dds"):
            r = run_once(transport, Path(tmp), args.domain, args.cpu)
            rep = r["reply"]
            print(
                f"{transport:8s} telemetry sample -> motor command at the vehicle: median "
                f"{rep['median'] * 1e3:.3f} ms, p99 {rep['p99'] * 1e3:.3f} ms, max "
                f"{rep['max'] * 1e3:.2f} ms ({rep['n']} steps); bridge compute median "
                f"{r['bridge_median'] * 1e3:.3f} ms, p99 {r['bridge_p99'] * 1e3:.3f} ms "
                f"(load average {os.getloadavg()[0]:.2f})"
            )


if __name__ == "__main__":
    main()
