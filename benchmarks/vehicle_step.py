"""Where a lockstep step of the vehicle goes, in one process (no client to wait for).

A real vehicle (``VehicleRuntime``, lockstep, one udpout link to a socket this script drains)
gets one SET_ACTUATOR_CONTROL_TARGET per step over loopback, as a companion would send it,
and each phase of its loop is timed: waiting on the socket (the command is already there),
reading and handling it, advancing the physics one period, building and sending the step's
telemetry. Prints the median per phase (steps in OFFBOARD, after a HOLD start).

Run: ``.venv/bin/python benchmarks/vehicle_step.py [STEPS] [REALISM ...] [--models]
[--repeats=N] [--wall]`` (default 3000 steps, ``ideal`` and ``nominal``, 3 repeats): the phases per
realism preset, then what the sensor, actuator and wind models of each preset add per step and
per 1 kHz physics tick against the first. ``--models`` adds one configuration per new model
(``ideal`` with only that model's ``SIM_*`` values from ``nominal``; the wind from ``harsh``),
so each model's own cost per tick is printed. The configurations run interleaved, ``N`` times
each, and the best median per phase counts: a burst of load on the shared machine then shifts
all of them alike rather than one. Phases are timed in the thread's CPU time
(:func:`time.thread_time`; ``--wall`` for wall time), so a preemption by another process does
not count. The load average is printed beside the figures. The
lockstep speed-up itself is benchmarks/vehicle_lockstep.py; this says which part to work on.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, read_params, write_params  # noqa: E402
from quadpayload.sim.vehicle.flight_controller import Spawn  # noqa: E402
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime  # noqa: E402
from quadpayload.sim.vehicle.sensing import served_params  # noqa: E402
from quadpayload.sim.wire.dialect import mavlink as mav  # noqa: E402

#: Time the phases in the thread's CPU time (``--wall``: perf_counter).
CPU_CLOCK = "--wall" not in sys.argv

#: Steps in HOLD before OFFBOARD is asked for (PX4 wants 1 s of commands first).
HOLD_STEPS = 300


#: The new models one at a time over ``ideal``: name -> the ``SIM_*`` values they take from
#: ``nominal`` (the wind from ``harsh``: nominal air is calm).
MODELS: dict[str, tuple[str, tuple[str, ...]]] = {
    "estimate + IMU": ("nominal", ("SIM_EST_RATE", "SIM_EST_LAT", "SIM_POS_NOISE", "SIM_POS_RW",
                                   "SIM_VEL_NOISE", "SIM_ATT_NOISE", "SIM_ATT_RW", "SIM_GYR_NOISE",
                                   "SIM_GYR_RW", "SIM_ACC_NOISE", "SIM_ACC_RW")),
    "cable encoder": ("nominal", ("SIM_CBL_RATE", "SIM_CBL_BITS", "SIM_CBL_NOISE", "SIM_CBL_LAT",
                                  "SIM_CBL_OFF_X", "SIM_CBL_OFF_Y")),
    "ESC telemetry": ("nominal", ("SIM_ESC_RATE", "SIM_ESC_NOISE")),
    "rotor lag + quantization": ("nominal", ("SIM_MOT_TAU", "SIM_MOT_STEPS", "SIM_CT_ERR",
                                             "SIM_KM_ERR")),
    "quad drag (calm air)": ("nominal", ("SIM_DRAG_QUAD",)),
    "wind + drag (harsh's)": ("harsh", ("SIM_WIND_N", "SIM_WIND_E", "SIM_WIND_W20",
                                        "SIM_DRAG_PAY", "SIM_DRAG_QUAD")),
}  # fmt: skip


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    steps = int(args[0]) if args else 3000
    levels = args[1:] or ["ideal", "nominal"]
    repeats = next((int(a.split("=")[1]) for a in sys.argv if a.startswith("--repeats=")), 3)
    configs: dict[str, Any] = {level: level for level in levels}
    if "--models" in sys.argv:
        configs.update({name: _model_params(*spec) for name, spec in MODELS.items()})
    print(f"load average before: {_load()}; {steps} steps per run, best of {repeats} "
          f"interleaved runs per configuration, {'CPU' if CPU_CLOCK else 'wall'} time")  # fmt: skip
    medians: dict[str, dict[str, float]] = {}
    for r in range(repeats):  # interleaved, so a burst of load hits every configuration alike
        for name, cfg in configs.items():
            m = run(steps, cfg, quiet=r < repeats - 1, label=name)
            best = medians.setdefault(name, m)
            for phase, v in m.items():
                best[phase] = min(best[phase], v)
    for name, m in medians.items():
        print(f"{name} (best of {repeats}):")
        for phase, v in m.items():
            print(f"  {phase:24s}: {v * 1e6:6.1f} us median")
    base = medians[levels[0]]
    ticks = 4  # 1 kHz physics ticks per 4 ms lockstep step
    for name in [n for n in medians if n != levels[0]]:
        m = medians[name]
        extra = m["step"] - base["step"]
        tel = m["telemetry out"] - base["telemetry out"]
        phys = m["physics, one period"] - base["physics, one period"]
        print(
            f"{name} against {levels[0]}: {extra * 1e6:+.1f} us per step "
            f"({100 * extra / base['step']:+.1f} %), {extra / ticks * 1e6:+.1f} us per physics "
            f"tick; telemetry {tel * 1e6:+.1f} us, physics {phys * 1e6:+.1f} us"
        )
    print(f"load average after: {_load()}")
    return 0


def _load() -> str:
    return ", ".join(f"{v:.2f}" for v in os.getloadavg()) + f" on {os.cpu_count()} CPUs"


def _model_params(level: str, names: tuple[str, ...]) -> Path:
    """A .params file: the shipped airframe at ``ideal`` with ``names`` at ``level``'s values."""
    pf = read_params(DEFAULT_PARAMS_PATH)
    ideal = served_params(pf.params, "ideal", None)
    source = served_params(pf.params, level, None)
    params = ideal.replace(**{n: source[n] for n in names})
    path = Path(tempfile.mkdtemp(prefix="vehicle_step_")) / "model.params"
    write_params(path, dataclasses.replace(pf, params=params))
    return path


def run(steps: int, realism: str | Path, quiet: bool = False, label: str = "") -> dict[str, float]:
    """Time ``steps`` OFFBOARD steps of a lockstep vehicle at ``realism`` (a preset, or a
    ``.params`` file taken as it is); median per phase, s."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    rt = VehicleRuntime(
        VehicleConfig(
            links=(f"udpout:127.0.0.1:{sink.getsockname()[1]}",),
            lockstep=True,
            spawn=Spawn(kind="hover"),
            realism=realism if isinstance(realism, str) else None,
            params_path=None if isinstance(realism, str) else realism,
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
    # The thread's CPU time, not wall time: a preemption by another process on the shared
    # machine does not count against the phase it interrupts (every phase here is CPU work:
    # the command is already in the socket, the sink is drained without waiting).
    clock = time.thread_time if CPU_CLOCK else time.perf_counter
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
    if not quiet:
        print(f"{label or realism}: vehicle mode {rt.fc.mode.name}, {len(times['step'])} steps "
              f"timed, load average {_load()}")  # fmt: skip
    rt.close()
    sink.close()
    return {name: statistics.median(values) for name, values in times.items()}


if __name__ == "__main__":
    raise SystemExit(main())
