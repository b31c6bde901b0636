"""``quadpayload demo``: the main job, end to end on the simulated vehicle.

Starts ``quadpayload sim`` as its own process on loopback (``--realism nominal``: the noisy,
late estimate, the cable encoder, 30 ms rotors), then flies the paper's step and the star with
the robust mixed design through ``quadpayload fly`` (another process) on the bridge's
estimator, the star ending in LAND; scores each flight against the truth in the vehicle's own
``.tlog`` and writes each flight's logs and figures and a Markdown report to ``--out``.
"""

from __future__ import annotations

import argparse

from quadpayload.bridge.commands.flight_args import add_design_argument, add_state_source_argument

#: SIM_MOT_TAU of each realism preset (docs/vehicle.md), s.
MOTOR_LAG_S = {"ideal": 0.0, "nominal": 0.030, "harsh": 0.050}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        metavar="DIR",
        default="demo_out",
        help="where the logs, figures and report go (default demo_out)",
    )
    add_design_argument(parser)
    parser.add_argument(
        "--lockstep",
        action="store_true",
        help="run the vehicle in lockstep (deterministic, as fast as it goes)",
    )
    parser.add_argument(
        "--rate", type=float, default=250.0, metavar="HZ", help="control rate, Hz (default 250)"
    )
    parser.add_argument("--params", metavar="FILE", help=".params file for the vehicle")
    parser.add_argument(
        "--cpu",
        metavar="LIST",
        help="pin the vehicle and the bridge to these CPUs (sim/fly --cpu); with --lockstep the "
        "default is one CPU for both (they take turns: the fastest hand-over), 'all' to not pin",
    )
    add_state_source_argument(
        parser,
        "what the bridge flies on (fly --state-source; default estimate; truth runs the "
        "vehicle with --truth, for comparison)",
    )
    parser.add_argument(
        "--realism",
        choices=("ideal", "nominal", "harsh"),
        default="nominal",
        help="the vehicle's sensor, actuator and wind models (sim --realism; default nominal)",
    )


def run(args: argparse.Namespace) -> int:
    import json
    import socket
    import subprocess
    import sys
    from pathlib import Path

    from quadpayload.bridge.analysis import log_tools
    from quadpayload.bridge.analysis.estimation_plot import plot_estimate
    from quadpayload.firmware_params import QuadPayloadError

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def say(line: str) -> None:
        print(f"quadpayload demo: {line}", file=sys.stderr, flush=True)

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        gcs_port = _free_port()  # while ``port`` is held, so the two differ
    cli = [sys.executable, "-m", "quadpayload.bridge.cli"]
    # The vehicle sends the exact state (PAYLOAD_STATE, --truth) only for a flight on the
    # truth; on the estimate its own log (--log, below) is the truth the flights are scored by.
    sim_cmd = [*cli, "sim", "--realism", args.realism, "--link", f"udpout:127.0.0.1:{port}"]
    if args.state_source == "truth":
        sim_cmd.append("--truth")
    if args.lockstep:
        # Lockstep advances only on motor commands, so nothing could fly a takeoff: start in
        # the air (armed, in Hold), as after one.
        sim_cmd += ["--lockstep", "--spawn", "hover"]
    else:
        # PX4 SITL's flow: landed and disarmed; a ground station arms and takes off.
        sim_cmd += ["--link", f"udpout:127.0.0.1:{gcs_port}"]
    if args.params:
        sim_cmd += ["--params", args.params]
    cpu = _cpu_choice(args.cpu, args.lockstep)
    pin = [] if cpu is None else ["--cpu", cpu]
    sim_cmd += pin
    # The vehicle's own log holds the truth (PAYLOAD_STATE) the flights are scored against.
    truth_log = out / "vehicle.tlog"
    sim_cmd += ["--log", str(truth_log)]
    say(f"starting the simulated vehicle: {' '.join(sim_cmd[2:])}")
    sim_log = open(out / "vehicle.log", "w")  # noqa: SIM115 - closed below
    sim = subprocess.Popen(sim_cmd, stdout=sim_log, stderr=subprocess.STDOUT)
    flights = []
    # The presets' rotor time constant (SIM_MOT_TAU), which the estimator is told (a real
    # airframe's would come from its ESC and motor data).
    motor_lag_s = MOTOR_LAG_S[args.realism]
    try:
        if not args.lockstep:
            _take_off(gcs_port, say)
        for mission, end in (("step", "hold"), ("star", "land")):
            log_dir = out / mission
            cmd = [*cli, "fly", "--connect", f"udpin:127.0.0.1:{port}", "--design", args.design,
                   "--mission", mission, "--rate", f"{args.rate:g}", "--log", str(log_dir),
                   "--gains-cache", str(out / "gains-cache"), "--end", end,
                   "--no-resynthesis", "--state-source", args.state_source, *pin]  # fmt: skip
            if args.state_source == "estimate":
                cmd += ["--cable-sensor", "mavlink", "--motor-lag", f"{motor_lag_s:g}",
                        "--sensing-grade", "harsh" if args.realism == "harsh" else "nominal"]
            if args.lockstep:
                # Lockstep has no wall-clock deadline: a loaded machine may pause the vehicle
                # process for longer than the real-time limit without anything being wrong.
                cmd += ["--max-age", "2.0"]
            say(f"flying the {mission} mission: {' '.join(cmd[2:])}")
            res = subprocess.run(cmd, timeout=600)
            if sim.poll() is not None:
                raise QuadPayloadError(f"the vehicle process ended (see {out / 'vehicle.log'})")
            if res.returncode != 0:
                raise QuadPayloadError(f"the {mission} flight failed (exit {res.returncode}); "
                                       f"its logs are in {log_dir}")  # fmt: skip
            summary = log_tools.summarize(log_dir, truth_log if truth_log.exists() else None)
            summary.update(realism=args.realism, motor_lag_s=motor_lag_s)
            figures = log_tools.plot(log_dir)
            figures += plot_estimate(log_dir, truth_log if truth_log.exists() else None)[0]
            flights.append((mission, end, summary, figures))
        if not args.lockstep:
            _wait_disarmed(gcs_port, say)
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait(timeout=10)
        sim_log.close()
    report = out / "report.md"
    report.write_text(_report(flights, args, out))
    (out / "metrics.json").write_text(json.dumps(
        {m: _json_clean(s) for m, _, s, _ in flights}, indent=2) + "\n")  # fmt: skip
    say(f"report: {report}")
    print(report)
    return 0


def _cpu_choice(cpu: str | None, lockstep: bool) -> str | None:
    """The ``--cpu`` both processes get: the user's (``all``: none); in lockstep by default one
    CPU this process may use, the last (docs/vehicle.md, "Lockstep": one core hands over by a
    context switch, two idle and wake each other)."""
    import os

    if cpu is not None:
        return None if cpu == "all" else cpu
    if not lockstep or not hasattr(os, "sched_getaffinity"):
        return None
    return str(max(os.sched_getaffinity(0)))


def _json_clean(value):
    """NaN -> None (JSON has no NaN), through nested blocks (``estimation``)."""
    if isinstance(value, dict):
        return {k: _json_clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_clean(v) for v in value]
    return None if isinstance(value, float) and value != value else value


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _gcs(port: int):
    from pymavlink import mavutil

    from quadpayload.sim.wire.dialect import register_with_mavutil

    register_with_mavutil()
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="quadpayload",
                                      source_system=255, source_component=190)  # fmt: skip


def _take_off(port: int, say) -> None:
    """Arm and take off as a ground station would (PX4 flow), then wait for Hold at altitude."""
    import math
    import time

    from quadpayload.bridge.flight.connection import MAV_STATE_BOOT, READY_TIMEOUT_S, recv_until
    from quadpayload.firmware_params import QuadPayloadError

    conn = _gcs(port)
    try:
        hb = conn.wait_heartbeat(timeout=30)
        if hb is None:
            raise QuadPayloadError("no heartbeat from the simulated vehicle within 30 s")
        if hb.system_status == MAV_STATE_BOOT:
            say("the vehicle is starting (compiling its physics on a first run) ...")
            ready = recv_until(conn, lambda m: m.get_type() == "HEARTBEAT"
                               and m.system_status != MAV_STATE_BOOT, READY_TIMEOUT_S)  # fmt: skip
            if ready is None:
                raise QuadPayloadError(
                    f"the simulated vehicle is still starting after {READY_TIMEOUT_S:g} s"
                )
        mav = conn.mav
        say("vehicle on the ground, disarmed: arming and taking off (MAV_CMD_NAV_TAKEOFF)")
        mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        time.sleep(0.5)
        mav.command_long_send(1, 1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        deadline = time.monotonic() + 60.0
        landed_state, mode = None, None
        while time.monotonic() < deadline:
            m = conn.recv_match(type=["HEARTBEAT", "EXTENDED_SYS_STATE"], blocking=True,
                                timeout=0.5)  # fmt: skip
            if m is None:
                continue
            if m.get_type() == "EXTENDED_SYS_STATE":
                landed_state = m.landed_state
            elif m.get_srcComponent() == 1:
                mode = (m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF
            if landed_state == 2 and mode == (4, 3):  # IN_AIR, AUTO.LOITER
                say("airborne with the payload hanging, in Hold: handing over to the bridge")
                return
        raise QuadPayloadError("the takeoff did not reach Hold in the air within 60 s")
    finally:
        conn.close()


def _wait_disarmed(port: int, say) -> None:
    import time

    conn = _gcs(port)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.get_srcComponent() == 1 and not m.base_mode & 128:
                say("landed beside the payload and disarmed by itself")
                return
        say("warning: the vehicle had not disarmed 60 s after the landing began")
    finally:
        conn.close()


def _cell(value) -> str:
    import math

    if isinstance(value, float):
        return "n/a" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def _report(flights: list, args: argparse.Namespace, out: object) -> str:
    from pathlib import Path

    lines = [
        "# quadpayload demo",
        "",
        f"Simulated vehicle ({'lockstep' if args.lockstep else 'real time'}) and the bridge in "
        f"two processes over loopback UDP; {args.design} design, control at {args.rate:g} Hz; "
        f"the vehicle at realism {args.realism}, the bridge on the "
        f"{'estimate' if args.state_source == 'estimate' else 'truth'}. Tracking figures are "
        "the true payload's (the vehicle's own log); estimation figures the estimator's error "
        "against that truth.",
        "",
    ]
    for mission, end, summary, figures in flights:
        # The tracking figures (against the truth) and, beside them, the estimator's.
        tracking = [(k, v) for k, v in summary.items() if not isinstance(v, dict)]
        estimation = list(summary.get("estimation", {}).items())
        lines += [f"## {mission} (ends in {end.upper()})", "",
                  "| tracking | value | estimation | value |", "|---|---|---|---|"]  # fmt: skip
        for i in range(max(len(tracking), len(estimation))):
            cells = []
            for rows in (tracking, estimation):
                key, value = rows[i] if i < len(rows) else ("", "")
                cells += [f"`{key}`" if key else "", _cell(value)]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        for fig in figures:
            rel = Path(fig).relative_to(Path(out))
            lines.append(f"![{rel.stem}]({rel.as_posix()})")
        lines += ["", f"Logs: `{mission}/flight.tlog` (every packet both ways), "
                  f"`{mission}/internals.csv`, `{mission}/events.jsonl`"
                  + (f", `{mission}/estimator.csv`." if "estimation" in summary else "."),
                  ""]  # fmt: skip
    return "\n".join(lines)
