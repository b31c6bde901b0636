"""``quadpayload fly``: the companion bridge — connect, get gains, engage, fly, hand back."""

from __future__ import annotations

import argparse
import math

from quadpayload.bridge.commands.cpu import add_cpu_argument, pin_to_cpus
from quadpayload.bridge.commands.dds_args import add_dds_arguments
from quadpayload.bridge.commands.flight_args import add_design_argument, add_state_source_argument

#: Motor outputs on PX4's DDS interface (``--transport dds``).
DDS_OUTPUTS = ("actuator-motors", "thrust-torque")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect",
        metavar="URL",
        default="udpin:127.0.0.1:14540",
        help="pymavlink connection string (default udpin:127.0.0.1:14540: loopback only; "
        "give udpin:0.0.0.0:14540 to listen on every interface)",
    )
    add_design_argument(parser)
    parser.add_argument(
        "--no-prefilter",
        action="store_true",
        help="fly the mission's set-point jumps as jumps (the paper's step as printed) instead "
        "of through the set-point prefilter",
    )
    parser.add_argument(
        "--mission",
        default="step",
        metavar="step|star|FILE",
        help="the paper's step, the star, or a JSON mission file",
    )
    parser.add_argument(
        "--rate", type=float, default=250.0, metavar="HZ", help="control rate, Hz (default 250)"
    )
    parser.add_argument(
        "--output",
        choices=("mavlink", "can", "actuator-motors", "thrust-torque", "rates"),
        default=None,
        help="motor commands: MAVLink SET_ACTUATOR_CONTROL_TARGET (PX4 <= v1.13 and this "
        "simulator), DroneCAN, or over DDS (--transport dds) PX4's ActuatorMotors or "
        "VehicleThrustSetpoint + VehicleTorqueSetpoint; default mavlink, actuator-motors with "
        "--transport dds; or rates: body-rate + thrust setpoints (SET_ATTITUDE_TARGET over "
        "MAVLink) through the vehicle's PX4 rate loop",
    )
    parser.add_argument(
        "--motor-tau",
        type=float,
        metavar="S",
        help="--output rates: rotor time constant the rates design assumes, s (default 0.02)",
    )
    parser.add_argument(
        "--transport",
        choices=("mavlink", "dds"),
        default="mavlink",
        help="dds: offboard signal, motor commands, mode and arming over PX4's uXRCE-DDS "
        "topics (parameters and telemetry stay on the MAVLink link); default mavlink",
    )
    parser.add_argument(
        "--airframe",
        metavar="FILE",
        help="the airframe's .params file: the physics (QP_*) a stock PX4 does not serve; "
        "what the vehicle serves (CA_ROTOR*, COM_*) wins",
    )
    add_dds_arguments(parser)
    parser.add_argument(
        "--can-interface",
        metavar="I",
        default="socketcan",
        help="python-can interface for --output can (default socketcan)",
    )
    parser.add_argument(
        "--can-channel",
        metavar="C",
        default="vcan0",
        help="python-can channel for --output can (default vcan0)",
    )
    parser.add_argument(
        "--can-node-id", type=int, default=1, metavar="N", help="our DroneCAN node id (default 1)"
    )
    parser.add_argument("--log", metavar="DIR", help="write flight.tlog, internals.csv, "
                        "events.jsonl and the gains here")  # fmt: skip
    parser.add_argument(
        "--max-tilt",
        type=float,
        default=math.degrees(0.8),
        metavar="DEG",
        help="safety envelope: hand back when the quad tilts more than this, deg (45.8)",
    )
    parser.add_argument(
        "--max-error",
        type=float,
        default=3.0,
        metavar="M",
        help="safety envelope: hand back when the payload is farther from the reference, m (3)",
    )
    parser.add_argument(
        "--arrival-tolerance",
        type=float,
        default=0.25,
        metavar="M",
        help="the payload must end the mission within this of the reference, or the flight "
        "ends 'off target' (exit 1), m (0.25)",
    )
    parser.add_argument(
        "--max-age",
        type=float,
        default=0.25,
        metavar="S",
        help="hand back to Hold when an input is older than this, s (0.25)",
    )
    parser.add_argument(
        "--end",
        choices=("hold", "land"),
        default="hold",
        help="mode at the end of the mission (default hold)",
    )
    parser.add_argument("--signing-key", metavar="FILE",
                        help="sign every packet: key file with 32 bytes, 64 hex digits or a "
                        "passphrase")  # fmt: skip
    parser.add_argument(
        "--gains-cache",
        metavar="DIR",
        help="gains cache directory (default ~/.cache/quadpayload/gains)",
    )
    add_cpu_argument(parser)
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="run the control loop under SCHED_FIFO priority N (1..99; needs the permission; "
        "default 0: normal priority)",
    )
    parser.add_argument(
        "--no-resynthesis",
        action="store_true",
        help="keep the gains when a physics parameter changes in flight",
    )
    add_state_source_argument(
        parser,
        "what the law flies on: the estimator (from PX4's estimate, the IMU, ESCs and the "
        "cable sensor; the default) or, for comparison, the truth (PAYLOAD_STATE: needs the "
        "vehicle's --truth)",
    )
    parser.add_argument(
        "--cable-sensor",
        choices=("mavlink", "none"),
        default="mavlink",
        help="the cable-angle encoder's input for --state-source estimate: CABLE_SENSOR "
        "messages, or none fitted (default mavlink)",
    )
    parser.add_argument(
        "--sensing-grade",
        choices=("nominal", "harsh"),
        default="nominal",
        help="the airframe's sensing the estimator is configured for, as the vehicle's "
        "--realism presets: nominal (RTK-grade position, 12-bit encoder, calm air; the "
        "default) or harsh (plain GNSS, 10-bit encoder, gusts: the wind's force estimated, "
        "cable length and payload mass taken as known, wider bounds)",
    )
    parser.add_argument(
        "--motor-lag",
        type=float,
        default=None,
        metavar="S",
        help="rotor time constant the estimator assumes for commanded speeds, s (default: the "
        "airframe's nominal 0.03 the robust design assumes; 0 for ideal rotors). ESC_STATUS "
        "speeds are used where the vehicle sends them, and alone with --output rates",
    )
    parser.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="give up without a vehicle heartbeat after this long (10 s)",
    )


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from pathlib import Path

    from quadpayload.bridge.flight.config import GAINS_FILE, FlightConfig, FlightError
    from quadpayload.bridge.flight.flight import Flight
    from quadpayload.bridge.flight.gains_cache import GainsCache, resynthesis_worker
    from quadpayload.bridge.flight.mission import MissionSpec
    from quadpayload.bridge.flight.outcome import exit_code, write_outcome
    from quadpayload.bridge.flight.outputs import MavlinkMotorOutput, load_signing_key_file
    from quadpayload.bridge.flight.priority import apply_rt_priority
    from quadpayload.bridge.flight.session import connect

    def say(line: str) -> None:
        print(f"quadpayload fly: {line}", file=sys.stderr, flush=True)

    # A background re-synthesis holds the GIL in pure-Python stretches; switching threads
    # more often than every 5 ms (the default) keeps the control loop's latency low meanwhile.
    sys.setswitchinterval(5e-4)
    config = FlightConfig(design=args.design, rate_hz=args.rate, max_age_s=args.max_age,
                                 end_action=args.end, max_tilt_rad=math.radians(args.max_tilt),
                                 max_error_m=args.max_error,
                                 arrival_tolerance_m=args.arrival_tolerance,
                                 prefilter=not args.no_prefilter)  # fmt: skip
    mission = MissionSpec.from_arg(args.mission)
    key = load_signing_key_file(args.signing_key) if args.signing_key else None
    log_dir = Path(args.log) if args.log else None
    output_kind = args.output or ("actuator-motors" if args.transport == "dds" else "mavlink")
    if (output_kind in DDS_OUTPUTS) != (args.transport == "dds"):
        raise FlightError("--output actuator-motors and thrust-torque go with --transport dds "
                          "(and --transport dds with one of them)")  # fmt: skip
    local = None
    if args.airframe:
        from quadpayload.firmware_params import read_params

        local = read_params(args.airframe).params
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
    if args.output == "rates":
        from quadpayload.bridge.flight.ardupilot import check_rates_autopilot
        from quadpayload.bridge.flight.rates_flight import fly_rates

        session = connect(args.connect, config.rate_hz, args.heartbeat_timeout, log_dir, key,
                          say, check_heartbeat=check_rates_autopilot,
                          local_params=local, state_source=args.state_source)  # fmt: skip
        # The rate setpoints are not rotor speeds: the estimator predicts with the ESCs'.
        estimated = _estimated(args, session, log_dir, say, esc_only=True)

        def pin() -> None:
            if args.cpu:
                say(f"control loop pinned to CPU {','.join(map(str, pin_to_cpus(args.cpu)))}")

        return fly_rates(args, session, config, mission, log_dir, say, pin, estimated)
    session = connect(args.connect, config.rate_hz, args.heartbeat_timeout, log_dir,
                      key, say, local_params=local, state_source=args.state_source)  # fmt: skip
    cache = GainsCache(args.gains_cache)
    say(f"gains: {args.design} design for airframe {session.airframe.params_hash()[:16]} ...")
    gains, cached = cache.get(args.design, session.airframe)
    say(
        "gains loaded from the cache"
        if cached
        else f"gains synthesized and cached in {cache.path(args.design, session.airframe)}"
    )
    if log_dir is not None:
        gains.save(log_dir / GAINS_FILE)
    executor = None
    if not args.no_resynthesis:
        say("preparing live re-synthesis in a worker process (builds the LMI problem once) ...")
        t0 = time.monotonic()
        executor = resynthesis_worker(args.design, session.airframe)
        say(f"re-synthesis worker ready in {time.monotonic() - t0:.1f} s")
    # After the synthesis and the worker's start: neither runs pinned or at real-time priority.
    if args.cpu:
        say(f"control loop pinned to CPU {','.join(map(str, pin_to_cpus(args.cpu)))}")
    apply_rt_priority(args.rt_priority, say)
    transport = commander = None
    if output_kind in DDS_OUTPUTS:
        from quadpayload.bridge.flight.dds_transport import (
            ActuatorMotorsOutput,
            DdsCommander,
            DdsTransport,
            ThrustTorqueOutput,
        )

        transport = DdsTransport(args.dds_domain, args.px4_release, args.dds_namespace,
                                 session.conn.target_system,
                                 session.conn.target_component)  # fmt: skip
        say(f"DDS domain {args.dds_domain} (PX4 {args.px4_release} topics): waiting for the "
            "vehicle's uXRCE-DDS endpoint ...")  # fmt: skip
        transport.wait_matched(args.heartbeat_timeout)
        thr_mdl_fac = session.params.paramset()["THR_MDL_FAC"]
        if output_kind == "thrust-torque":
            output = ThrustTorqueOutput(transport, thr_mdl_fac, lambda: flight.airframe)
        else:
            output = ActuatorMotorsOutput(transport, thr_mdl_fac)
        commander = DdsCommander(transport)
    elif output_kind == "can":
        from quadpayload.bridge.flight.outputs_can import CanMotorOutput

        output = CanMotorOutput(args.can_interface, args.can_channel, args.can_node_id,
                                airframe=session.airframe)  # fmt: skip
    else:
        output = MavlinkMotorOutput(session.conn, session.conn.target_system,
                                    session.conn.target_component)  # fmt: skip
    estimated = _estimated(args, session, log_dir, say)
    conn = session.conn
    if transport is not None and estimated is not None:  # the state over DDS too
        from quadpayload.bridge.flight import dds_state

        conn = dds_state.attach(session, transport, estimated, say)
    try:
        flight = Flight(conn, session.params, gains, mission, output, config,
                               log_dir, cache, say,
                               resynthesize=not args.no_resynthesis,
                               executor=executor, commander=commander,
                               estimated=estimated)  # fmt: skip
        if transport is not None:
            if conn is not session.conn:  # the readings' time back on the DDS stamps' clock
                output.sample_time_us = lambda: conn.stamp_us(flight.vehicle_t_s)
            else:
                output.sample_time_us = lambda: int(round((flight.vehicle_t_s or 0.0) * 1e6))
        outcome = flight.run()
        if transport is not None:
            counts = ", ".join(f"{n} {c}" for n, c in transport.counts.items())
            say(f"DDS: {output.sent} {output_kind} commands sent; received {counts}")
    finally:
        if executor is not None:
            executor.shutdown(wait=False, cancel_futures=True)
        output.close()
        if transport is not None:
            transport.close()
        if session.tlog is not None:
            session.tlog.close()
        session.conn.close()
    write_outcome(log_dir, outcome)
    return exit_code(outcome)


def _estimated(args: argparse.Namespace, session, log_dir, say, esc_only: bool = False):
    """The estimator for ``--state-source estimate`` (None on the truth)."""
    if args.state_source != "estimate":
        return None
    from quadpayload.bridge.estimation import EstimatorConfig
    from quadpayload.bridge.flight.state_estimate import for_session

    config = EstimatorConfig.for_grade(args.sensing_grade)
    return for_session(session, args.cable_sensor, args.motor_lag, log_dir, say,
                       config=config, esc_only=esc_only)  # fmt: skip
