"""Where a lockstep step of the vehicle goes, in one process (no client to wait for).

A real vehicle (``VehicleRuntime``, lockstep, one udpout link to a socket this script drains)
gets one SET_ACTUATOR_CONTROL_TARGET per step over loopback, as a companion would send it,
and each phase of its loop is timed: waiting on the socket (the command is already there),
reading and handling it, advancing the physics one period, building and sending the step's
telemetry. Prints the median per phase (steps in OFFBOARD, after a HOLD start).

Run: ``.venv/bin/python benchmarks/vehicle_step.py [STEPS] [REALISM ...]`` (default 3000 steps,
``ideal`` and ``nominal``): the phases per realism preset, then what the sensor, actuator and
wind models of each preset add per step and per 1 kHz physics tick against ``ideal``. The
lockstep speed-up itself is benchmarks/vehicle_lockstep.py; this says which part to work on.
"""

from __future__ import annotations

import socket
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from quadpayload.sim.vehicle.flight_controller import Spawn  # noqa: E402
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime  # noqa: E402
from quadpayload.sim.wire.dialect import mavlink as mav  # noqa: E402

#: Steps in HOLD before OFFBOARD is asked for (PX4 wants 1 s of commands first).
HOLD_STEPS = 300


def main() -> int:
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 3000
    levels = sys.argv[2:] or ["ideal", "nominal"]
    medians = {level: run(steps, level) for level in levels}
    base = medians[levels[0]]
    ticks = 4  # 1 kHz physics ticks per 4 ms lockstep step
    for level in levels[1:]:
        m = medians[level]
        extra = m["step"] - base["step"]
        tel = m["telemetry out"] - base["telemetry out"]
        phys = m["physics, one period"] - base["physics, one period"]
        print(
            f"{level} against {levels[0]}: {extra * 1e6:+.1f} us per step "
            f"({100 * extra / base['step']:+.1f} %), {extra / ticks * 1e6:+.1f} us per physics "
            f"tick; telemetry {tel * 1e6:+.1f} us, physics {phys * 1e6:+.1f} us"
        )
    return 0


def run(steps: int, realism: str) -> dict[str, float]:
    """Time ``steps`` OFFBOARD steps of a lockstep vehicle at ``realism``; median per phase, s."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    rt = VehicleRuntime(
        VehicleConfig(
            links=(f"udpout:127.0.0.1:{sink.getsockname()[1]}",),
            lockstep=True,
            spawn=Spawn(kind="hover"),
            realism=realism,
            truth=True,  # what the bridge's lockstep flights use today
        )
    )
    vehicle_addr = rt.links.links[0].sock.getsockname()
    companion = mav.MAVLink(None, 255, 190)
    ticks = round(rt.config.lockstep_period_s / rt.config.dt_s)

    def drain() -> None:
        try:
            while True:
                sink.recv(65535)
        except BlockingIOError:
            pass

    rt._emit_telemetry()
    rt.links.flush()
    times: dict[str, list[float]] = defaultdict(list)
    clock = time.perf_counter
    for k in range(HOLD_STEPS + steps):
        if k == HOLD_STEPS:
            offboard = mav.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
            sink.sendto(offboard.pack(companion), vehicle_addr)
        cmd = mav.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.7] * 4 + [0] * 4)
        sink.sendto(cmd.pack(companion), vehicle_addr)
        t0 = clock()
        rt._wait_for_input(0.2)
        t1 = clock()
        while not rt._service(until_motor=True):
            pass
        t2 = clock()
        rt._advance(ticks)
        t3 = clock()
        rt._emit_telemetry()
        rt.links.flush()
        t4 = clock()
        drain()
        if k >= HOLD_STEPS + 10:
            for name, a, b in (("wait (input ready)", t0, t1), ("read + handle command", t1, t2),
                               ("physics, one period", t2, t3), ("telemetry out", t3, t4),
                               ("step", t0, t4)):  # fmt: skip
                times[name].append(b - a)
    print(f"realism {realism}: vehicle mode {rt.fc.mode.name}, {len(times['step'])} steps timed")
    for name, values in times.items():
        print(f"  {name:24s}: {statistics.median(values) * 1e6:6.1f} us median")
    rt.close()
    sink.close()
    return {name: statistics.median(values) for name, values in times.items()}


if __name__ == "__main__":
    raise SystemExit(main())
