"""Lockstep vehicle driven by a 250 Hz pymavlink command loop over loopback UDP.

Runs ``quadpayload sim --lockstep`` in a subprocess; this script is the companion: for each
step it reads the step's telemetry up to its PAYLOAD_STATE (one blocking read per datagram,
pymavlink's parser), then sends the next motor command (hover, then OFFBOARD). Prints vehicle
time / wall time (goal: >= 10x real time).

Vehicle and client take turns, so by default both are pinned to one CPU (``--cpu``, as a user
would run them): the hand-over is then a context switch. ``--two-cores`` leaves them to the
scheduler, where each hand-over wakes an idle vCPU (about 100 us here, see docs/vehicle.md).

Usage: ``.venv/bin/python benchmarks/vehicle_lockstep.py [VEHICLE_SECONDS] [--two-cores]
[--rt] [--realism=LEVEL]`` (default 20 s; ``--rt`` runs both under SCHED_FIFO priority 10, needs
root; ``--realism=ideal|nominal|harsh`` sets the vehicle's sensor models, default the file's).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from machine import cpu_steal_jiffies, steal_fraction  # noqa: E402  (benchmarks/ on sys.path)
from pymavlink import mavutil  # noqa: E402

from benchmarks._support import stop_process  # noqa: E402
from quadpayload.sim.wire.dialect import register_with_mavutil  # noqa: E402


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    vehicle_s = float(args[0]) if args else 20.0
    rt = "--rt" in sys.argv
    pinned = "--two-cores" not in sys.argv
    cpu = max(os.sched_getaffinity(0))
    if pinned:
        os.sched_setaffinity(0, {cpu})
    if rt:  # both sides under SCHED_FIFO, as PX4 SITL runs on Linux (needs root)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    period = 0.004
    register_with_mavutil()
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", dialect="quadpayload", source_system=255, source_component=190
    )
    import json
    import tempfile

    stats_path = Path(tempfile.mkdtemp()) / "stats.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            *(
                ["-m", "cProfile", "-o", os.environ["QP_PROFILE"]]
                if os.environ.get("QP_PROFILE")
                else []
            ),
            "-m",
            "quadpayload.bridge.cli",
            "sim",
            "--spawn",
            "hover",
            "--lockstep",
            "--truth",  # each step's telemetry ends with its PAYLOAD_STATE
            *[a for a in sys.argv[1:] if a.startswith("--realism=")],
            "--link",
            f"udpout:127.0.0.1:{port}",
            "--duration",
            str(vehicle_s),
            "--stats-json",
            str(stats_path),
            *(["--rt-priority", "10"] if rt else []),
            *(["--cpu", str(cpu)] if pinned else []),
        ],
        cwd=Path(__file__).resolve().parents[1],
    )
    steal0 = cpu_steal_jiffies(cpu if pinned else None)
    conn.port.settimeout(0.5)  # one blocking recvfrom per datagram, not poll + select
    try:
        steps = int(round(vehicle_s / period))
        u = [0.7, 0.7, 0.7, 0.7]
        received = 0
        t_start = None
        for k in range(steps):
            deadline = time.monotonic() + 30.0
            done = False
            while not done:
                try:
                    data = conn.recv()  # blocks for one datagram (the port has a timeout)
                except TimeoutError:
                    data = b""
                if not data:
                    if time.monotonic() > deadline or proc.poll() is not None:
                        print(f"no telemetry for step {k}", file=sys.stderr)
                        return 1
                    continue
                for m in conn.mav.parse_buffer(data) or ():
                    received += 1
                    if m.get_type() == "PAYLOAD_STATE":
                        done = True
            if k == 0:
                t_start = time.monotonic()  # start-up (imports, JIT) excluded
                c_start = time.process_time()
            if k == 300:
                conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
            conn.mav.set_actuator_control_target_send(0, 0, 1, 1, u + [0.0] * 4)
        wall = time.monotonic() - t_start
        client_cpu = time.process_time() - c_start
        sim_s = (steps - 1) * period
        proc.wait(30)
        stats = json.loads(stats_path.read_text())
        print(f"control steps            : {steps} at {1 / period:.0f} Hz")
        print(f"vehicle time             : {sim_s:.2f} s")
        print(f"wall time                : {wall:.2f} s")
        print(f"speed-up                 : {sim_s / wall:.1f}x real time (goal >= 10x)")
        print(f"messages per step        : {received / steps:.2f}")
        print(
            f"vehicle CPU per step     : {stats['run_cpu_s'] / steps * 1e6:.0f} us (its run loop)"
        )
        print(f"client CPU per step      : {client_cpu / steps * 1e6:.0f} us")
        cpu_bound = period / ((stats["run_cpu_s"] + client_cpu) / steps)
        print(f"CPU-bound speed-up       : {cpu_bound:.1f}x (if neither process waited for a core)")
        print(f"machine load average     : {os.getloadavg()[0]:.2f} (2 cores shared)")
        print(f"scheduling               : {'SCHED_FIFO 10 (both)' if rt else 'normal (CFS)'}")
        where = f"both on CPU {cpu} (--cpu {cpu})" if pinned else "left to the scheduler"
        print(f"placement                : {where}")
        frac = steal_fraction(steal0, cpu_steal_jiffies(cpu if pinned else None))
        if frac is not None:  # from the vehicle's start: a little start-up included
            whose = f"CPU {cpu}'s" if pinned else "the vCPUs'"
            print(f"CPU stolen by hypervisor : {100 * frac:.0f} % of {whose} time")
    finally:
        stop_process(proc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
