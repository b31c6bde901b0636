"""Real-time vehicle: CPU share and tick lateness at 1 kHz physics with PX4's default streams.

Runs ``quadpayload sim`` in a subprocess with its two default-rate links (an onboard one and a
GCS one) sending to sockets this script drains, for DURATION seconds, and prints:

- CPU time of the vehicle process / wall time (goal: at most 0.5 of one core),
- the fraction of physics ticks that started more than 1 ms late (goal: < 1 %),
- the messages received per second.

Usage: ``.venv/bin/python benchmarks/vehicle_realtime.py [DURATION_S] [--rt]`` (default 20 s;
``--rt`` runs the vehicle with ``--rt-priority 10``, SCHED_FIFO as PX4 uses on Linux).
"""

from __future__ import annotations

import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import bare_tick_lateness, cpu_steal_jiffies  # noqa: E402  (benchmarks/ on sys.path)


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    duration = float(args[0]) if args else 20.0
    extra = ["--rt-priority", "10"] if "--rt" in sys.argv else []
    socks = []
    for _ in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    onboard, gcs = (s.getsockname()[1] for s in socks)
    stats_path = Path(tempfile.mkdtemp()) / "stats.json"
    cmd = [
        sys.executable,
        "-m",
        "bridge.cli",
        "sim",
        "--spawn",
        "hover",
        "--link",
        f"udpout:127.0.0.1:{onboard}",
        "--link",
        f"udpout:127.0.0.1:{gcs}?mode=normal",
        "--duration",
        str(duration),
        "--stats-json",
        str(stats_path),
        *extra,
    ]
    steal0 = cpu_steal_jiffies()
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1])
    received = 0
    deadline = t0 + duration + 60
    import select

    while proc.poll() is None and time.monotonic() < deadline:
        r, _, _ = select.select(socks, [], [], 0.1)
        for s in r:
            while True:
                try:
                    s.recv(65536)
                    received += 1
                except BlockingIOError:
                    break
    if proc.poll() is None:
        proc.kill()
        print("vehicle did not finish in time", file=sys.stderr)
        return 1
    wall = time.monotonic() - t0
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    stats = json.loads(stats_path.read_text())
    ticks = stats["ticks"]
    print(f"duration (vehicle time)   : {stats['vehicle_time_s']:.1f} s")
    print(f"process wall time         : {wall:.1f} s (includes ~1-2 s start-up)")
    cpu = usage.ru_utime + usage.ru_stime
    run_cpu, run_wall = stats["run_cpu_s"], stats["run_wall_s"]
    print(f"vehicle CPU, whole process: {cpu:.2f} s (start-up included)")
    print(
        f"vehicle CPU, loop only    : {run_cpu:.2f} s in {run_wall:.2f} s = "
        f"{run_cpu / run_wall:.3f} of one core (goal <= 0.5)"
    )
    print(f"physics ticks             : {ticks['ticks']}")
    print(
        f"ticks late by > 1 ms      : {ticks['late_1ms']} = {100 * ticks['late_fraction']:.2f} % "
        "(goal < 1 %)"
    )
    print(
        f"max / mean lateness       : {ticks['max_late_ms']:.2f} / {ticks['mean_late_ms']:.3f} ms"
    )
    print(f"datagrams received        : {received} = {received / stats['vehicle_time_s']:.0f}/s")
    print(f"machine load average      : {os.getloadavg()[0]:.2f} (2 cores shared)")
    print(f"scheduling                : {'SCHED_FIFO 10' if extra else 'normal (CFS)'}")
    steal1 = cpu_steal_jiffies()
    if steal1[1] > steal0[1]:
        frac = (steal1[0] - steal0[0]) / (steal1[1] - steal0[1])
        print(f"CPU stolen by hypervisor  : {100 * frac:.0f} % of the vCPUs' time")
    floor = bare_tick_lateness(3.0)
    print(
        f"bare 1 kHz sleep loop     : {100 * floor:.2f} % of ticks late by > 1 ms "
        "(this machine's floor)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
