"""``quadpayload sim``: the simulated PX4-like vehicle (MAVLink flight controller + physics).

With no arguments: the shipped airframe, an onboard link sending to UDP 127.0.0.1:14540, a
ground-station link sending to 127.0.0.1:14550, real-time clock. See docs/vehicle.md.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from quadpayload.bridge.commands.cpu import add_cpu_argument, pin_to_cpus
from quadpayload.bridge.commands.dds_args import add_dds_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", metavar="FILE", help=".params file (default: shipped airframe)")
    parser.add_argument(
        "--link",
        metavar="URL",
        action="append",
        help="link URL, repeatable: udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT, "
        "tcp:HOST:PORT, serial:DEVICE[:BAUD]; append ?mode=normal for PX4's GCS stream rates "
        "(default: udpout:127.0.0.1:14540 and udpout:127.0.0.1:14550?mode=normal)",
    )
    parser.add_argument(
        "--lockstep",
        action="store_true",
        help="advance the physics one control period per motor command",
    )
    parser.add_argument(
        "--lockstep-period",
        type=float,
        default=0.004,
        metavar="S",
        help="vehicle time per motor command in lockstep, s (default 0.004)",
    )
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key: 32 bytes, 64 hex digits or a passphrase",
    )
    parser.add_argument("--log", metavar="FILE.tlog", help="write every packet to a .tlog")
    parser.add_argument(
        "--write-params",
        action="store_true",
        help="write accepted PARAM_SETs back to the --params file (atomically)",
    )
    parser.add_argument(
        "--spawn",
        choices=("landed", "hover"),
        default="landed",
        help="start landed and disarmed (default, as PX4 SITL) or armed in Hold with the "
        "payload hanging at --spawn-altitude",
    )
    parser.add_argument(
        "--spawn-altitude",
        type=float,
        default=2.0,
        metavar="M",
        help="--spawn hover: payload altitude above the ground, m (default 2)",
    )
    parser.add_argument(
        "--imu-noise",
        nargs=2,
        type=float,
        metavar=("ACC", "GYRO"),
        help="HIGHRES_IMU noise standard deviations (m/s^2, rad/s): sets SIM_ACC_NOISE and "
        "SIM_GYR_NOISE",
    )
    parser.add_argument(
        "--realism",
        choices=("ideal", "nominal", "harsh"),
        help="sensor, actuator and wind models: ideal (exact, immediate telemetry, ideal "
        "rotors, calm air), nominal (RTK-grade estimate, 12-bit cable encoder, 30 ms rotors) "
        "or harsh (plain-GNSS estimate, slower sensors, wind); replaces every SIM_* value. "
        "Default: the --params file's SIM_* values (the shipped file's are nominal)",
    )
    parser.add_argument(
        "--truth",
        action="store_true",
        help="also send the exact state (PAYLOAD_STATE) on the links, for evaluation; the "
        "--log .tlog records it always",
    )
    parser.add_argument(
        "--true-params",
        metavar="FILE",
        help="fly the airframe of FILE (mass, cable, inertia, rotors may differ) while the "
        "parameter server and the onboard controller use --params",
    )
    parser.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    parser.add_argument(
        "--duration", type=float, metavar="S", help="stop after this much vehicle time, s"
    )
    parser.add_argument(
        "--stats-json",
        metavar="FILE",
        help="write run statistics (ticks late, counters) here at exit",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="run the loop under SCHED_FIFO priority N (1-99), as PX4 does on Linux; needs "
        "root or CAP_SYS_NICE",
    )
    add_cpu_argument(parser)
    parser.add_argument(
        "--can-interface",
        metavar="NAME",
        help="take motor commands from a CAN bus (python-can interface, e.g. socketcan, virtual)",
    )
    parser.add_argument("--can-channel", metavar="NAME", help="CAN channel (e.g. can0)")
    parser.add_argument("--can-node-id", type=int, default=20, help="DroneCAN node id")
    add_dds_arguments(parser)
    parser.add_argument(
        "--px4-params",
        metavar="FILE",
        help="serve this PX4 parameter dump over MAVLink instead of the project's set (a stock "
        "PX4 as a companion sees it: no QP_*); its CA_ROTOR*/COM_*/THR_MDL_FAC apply, the "
        "physics stays --params",
    )
    parser.add_argument(
        "--dds",
        action="store_true",
        help="also speak PX4's uXRCE-DDS interface (/fmu/in, /fmu/out topics on Cyclone DDS), "
        "as PX4 with uxrce_dds_client and a MicroXRCEAgent; MAVLink stays on",
    )
    parser.add_argument(
        "--px4-backend",
        action="store_true",
        help="be the physics simulator of real PX4 SITL firmware: listen on TCP --port for "
        "PX4's simulator_mavlink (HIL_SENSOR/HIL_GPS out, HIL_ACTUATOR_CONTROLS in, lockstep); "
        "see docs/px4_sitl.md",
    )
    parser.add_argument(
        "--port", type=int, default=4560, help="--px4-backend: TCP port PX4 connects to (4560)"
    )


def run(args: argparse.Namespace) -> int:
    import logging

    from quadpayload.firmware_params import QuadPayloadError
    from quadpayload.sim.vehicle.flight_controller import Spawn
    from quadpayload.sim.vehicle.runtime import DEFAULT_LINKS, VehicleConfig, VehicleRuntime
    from quadpayload.sim.wire.signing import load_signing_key

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise QuadPayloadError("--duration must be a positive number of seconds")
    if args.write_params and not args.params:
        raise QuadPayloadError("--write-params needs --params FILE (the shipped file stays as is)")
    if not math.isfinite(args.spawn_altitude) or args.spawn_altitude < 0:
        raise QuadPayloadError("--spawn-altitude must be >= 0 m")
    if args.px4_backend:
        return _run_px4_backend(args)
    config = VehicleConfig(
        params_path=Path(args.params) if args.params else None,
        px4_params_path=Path(args.px4_params) if args.px4_params else None,
        links=tuple(args.link) if args.link else DEFAULT_LINKS,
        lockstep=args.lockstep,
        lockstep_period_s=args.lockstep_period,
        signing_key=load_signing_key(args.signing_key) if args.signing_key else None,
        tlog_path=Path(args.log) if args.log else None,
        write_back=args.write_params,
        spawn=Spawn(kind=args.spawn, payload_position_nwu_m=(0.0, 0.0, args.spawn_altitude)),
        imu_noise_std=tuple(args.imu_noise) if args.imu_noise else None,
        seed=args.seed,
        realism=args.realism,
        truth=args.truth,
        true_params_path=Path(args.true_params) if args.true_params else None,
        duration_s=args.duration,
        can_interface=args.can_interface,
        can_channel=args.can_channel,
        can_node_id=args.can_node_id,
        dds=args.dds,
        dds_domain=args.dds_domain,
        dds_release=args.px4_release,
        dds_namespace=args.dds_namespace,
    )
    if args.rt_priority is not None:
        _set_realtime_priority(args.rt_priority)
    if args.cpu:
        pin_to_cpus(args.cpu)
    try:
        # The links open and the heartbeat (MAV_STATE_BOOT) starts at once; the physics is
        # built beside them (compiling its kernels on a fresh install, 15-30 s).
        vehicle = VehicleRuntime(config, physics_in_background=True)
    except ValueError as exc:
        raise QuadPayloadError(str(exc)) from None
    logging.getLogger("sim").info("vehicle up: links %s", ", ".join(config.links))
    stats: dict = {}
    try:
        stats = vehicle.run()
    except ValueError as exc:  # from building the physics, e.g. an airframe it cannot hover
        raise QuadPayloadError(str(exc)) from None
    except KeyboardInterrupt:
        vehicle.close()
        stats = vehicle.stats()
    finally:
        if args.stats_json:
            Path(args.stats_json).write_text(json.dumps(stats, indent=2, default=float))
    return 0


def _run_px4_backend(args: argparse.Namespace) -> int:
    import logging
    import sys

    from quadpayload.sim.vehicle.flight_controller import Spawn
    from quadpayload.sim.vehicle.px4_backend import Px4Backend, Px4BackendConfig

    config = Px4BackendConfig(
        params_path=Path(args.params) if args.params else None,
        port=args.port,
        seed=args.seed,
        spawn=Spawn(kind=args.spawn, payload_position_nwu_m=(0.0, 0.0, args.spawn_altitude)),
        duration_s=args.duration,
        tlog_path=Path(args.log) if args.log else None,
        realism=args.realism,
        true_params_path=Path(args.true_params) if args.true_params else None,
    )
    if args.cpu:
        pin_to_cpus(args.cpu)
    backend = Px4Backend(config)
    host, port = backend.address
    print(f"quadpayload sim: PX4 backend listening on tcp {host}:{port}; start PX4 SITL "
          "(docs/px4_sitl.md)", file=sys.stderr, flush=True)  # fmt: skip
    logging.getLogger("sim").info("px4 backend on %s:%d", host, port)
    try:
        stats = backend.run()
    except KeyboardInterrupt:
        backend.close()
        stats = {"vehicle_time_s": backend.now_s, "steps": backend.steps, **backend.counters}
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(stats, indent=2, default=float))
    return 0


def _set_realtime_priority(priority: int) -> None:
    import os

    from quadpayload.firmware_params import QuadPayloadError

    if not 1 <= priority <= 99:
        raise QuadPayloadError("--rt-priority must be 1..99")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, AttributeError, OSError) as exc:
        raise QuadPayloadError(
            f"cannot take SCHED_FIFO priority {priority} ({exc}); run as root, grant "
            "CAP_SYS_NICE, or leave --rt-priority out"
        ) from None
