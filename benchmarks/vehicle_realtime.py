"""Real-time vehicle: CPU share and tick lateness at 1 kHz physics with PX4's default streams.

Runs ``quadpayload sim`` in a subprocess with its two default-rate links (an onboard one and a
GCS one) sending to sockets this script drains, for DURATION seconds, and prints:

- CPU time of the vehicle process / wall time (goal: at most 0.5 of one core),
- the fraction of physics ticks that started more than 1 ms late (goal: < 1 %),
- the messages received per second.

The machine is a shared VM: its hypervisor takes a vCPU away now and then (both at once, for
about 20 ms, a few times a minute; one for 1-10 ms more often: docs/vehicle.md). So the
vehicle is pinned to one CPU and a probe shares it (a loop that only sleeps to each 1 kHz
tick, ``machine.tick_probe``; it wakes ahead of the busier vehicle, so only a stalled vCPU
makes it late). The vehicle's late ticks shared with the probe are printed apart.

Usage: ``.venv/bin/python benchmarks/vehicle_realtime.py [DURATION_S] [--rt] [--unpinned]
[--realism=LEVEL]``
(default 20 s; ``--rt`` runs the vehicle with ``--rt-priority 10``, SCHED_FIFO as PX4 uses
on Linux; ``--unpinned`` leaves the vehicle to the scheduler, with no probe).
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

from machine import (  # noqa: E402  (benchmarks/ is on sys.path)
    cpu_steal_jiffies,
    shared_late_ticks,
    steal_fraction,
)


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    duration = float(args[0]) if args else 20.0
    extra = ["--rt-priority", "10"] if "--rt" in sys.argv else []
    extra += [a.replace("=", " ").split()[i] for a in sys.argv if a.startswith("--realism=")
              for i in (0, 1)]  # fmt: skip
    pinned = "--unpinned" not in sys.argv
    cpus = sorted(os.sched_getaffinity(0))
    pinned = pinned and len(cpus) > 1
    vehicle_cpu = probe_cpu = cpus[-1]
    drain_cpu = cpus[0]
    if pinned:
        extra += ["--cpu", str(vehicle_cpu)]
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
        "quadpayload.bridge.cli",
        "sim",
        "--spawn",
        "hover",
        "--truth",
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
    steal0 = cpu_steal_jiffies(vehicle_cpu if pinned else None)
    t0 = time.monotonic()
    probe_path = stats_path.with_name("probe.json")
    probe = None
    if pinned:  # covers the vehicle's start-up too, so all of its run
        machine_py = str(Path(__file__).with_name("machine.py"))
        probe_args = ["probe", str(duration + 5.0), str(probe_cpu), str(probe_path)]
        probe = subprocess.Popen([sys.executable, machine_py, *probe_args])
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1])
    if pinned:
        os.sched_setaffinity(0, {drain_cpu})  # this script drains the links elsewhere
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
    steal1 = cpu_steal_jiffies(vehicle_cpu if pinned else None)
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # the vehicle's: the probe runs on
    if probe is not None:
        probe.wait(timeout=duration + 60)
    if proc.returncode != 0:
        print(f"vehicle exited with {proc.returncode}", file=sys.stderr)
        return 1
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
    policy = "SCHED_FIFO 10" if "--rt" in sys.argv else "normal (CFS)"
    print(f"scheduling                : {policy}")
    where = f"vehicle and probe on CPU {vehicle_cpu}" if pinned else "unpinned"
    print(f"placement                 : {where}")
    frac = steal_fraction(steal0, steal1)
    if frac is not None:
        whose = f"CPU {vehicle_cpu}'s" if pinned else "the vCPUs'"
        print(f"CPU stolen by hypervisor  : {100 * frac:.0f} % of {whose} time")
    if probe is not None and probe_path.exists():
        # The probe's ticks over the vehicle's run (not its start-up), 1 kHz as the physics.
        t_run = stats["run_start_monotonic_s"]
        p_late = [e for e in json.loads(probe_path.read_text())["late"]
                  if t_run <= e[0] < t_run + run_wall]  # fmt: skip
        p_ticks = round(run_wall / 1e-3)
        print(
            f"probe (sleep loop only)   : {len(p_late)} of {p_ticks} ticks late by > 1 ms "
            f"= {100 * len(p_late) / p_ticks:.2f} %, the machine's floor"
        )
        v_late = ticks["late_log_monotonic_s"]
        shared = shared_late_ticks(v_late, p_late)
        own = ticks["late_1ms"] - shared
        print(
            f"vehicle's late ticks      : {shared} when the probe was held up too, "
            f"{own} = {100 * own / ticks['ticks']:.2f} % otherwise"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
