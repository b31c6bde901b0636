"""``quadpayload paper``: the paper's Section 4 (step test, Figs. 3-7, star) and a report."""

from __future__ import annotations

import argparse
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        metavar="DIR",
        default="paper_out",
        help="output directory for figures, report.md, metrics.json (default: ./paper_out)",
    )
    parser.add_argument("--params", metavar="FILE", help=".params file (default: shipped airframe)")
    parser.add_argument(
        "--design",
        metavar="TOML",
        help="design configuration file (default: the synthesis defaults)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=20.0,
        metavar="S",
        help="simulated time of each step run, s (default 20)",
    )
    parser.add_argument(
        "--control-rate",
        type=float,
        default=250.0,
        metavar="HZ",
        help="control law rate, Hz (default 250)",
    )
    parser.add_argument(
        "--physics-rate",
        type=float,
        default=1000.0,
        metavar="HZ",
        help="RK4 physics rate, Hz (default 1000)",
    )
    parser.add_argument(
        "--motor-lag",
        type=float,
        default=0.0,
        metavar="S",
        help="first-order motor time constant, s (default 0)",
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="RAD_S",
        help="std of the input noise w on each rotor, rad/s (default 0)",
    )
    parser.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    parser.add_argument(
        "--star-segment",
        type=float,
        default=3.0,
        metavar="S",
        help="time per star edge, s (default 3)",
    )


def run(args: argparse.Namespace) -> int:
    from quadpayload.bridge.analysis.closed_loop import SimConfig
    from quadpayload.bridge.analysis.paper import PaperConfig, run_paper
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe

    start = time.perf_counter()

    def progress(message: str) -> None:
        print(f"[{time.perf_counter() - start:6.1f} s] {message}", file=sys.stderr, flush=True)

    airframe = Airframe.from_file(args.params or DEFAULT_PARAMS_PATH)
    sim = SimConfig(
        duration_s=args.duration,
        physics_rate_hz=args.physics_rate,
        control_rate_hz=args.control_rate,
        motor_lag_s=args.motor_lag,
        noise_std_rad_s=args.noise,
        seed=args.seed,
    )
    design_config = None
    if args.design:
        from quadpayload.bridge.control.design import load_design_config

        design_config = load_design_config(args.design)
    config = PaperConfig(sim=sim, star_segment_s=args.star_segment, design_config=design_config)
    metrics = run_paper(args.out, airframe, config, progress)
    failed = [c for c in metrics["claims"] if not c["holds"]]
    for c in metrics["claims"]:
        print(f"{'holds' if c['holds'] else 'FAILS'}: {c['text']} ({c['detail']})")
    print(f"report: {args.out}/report.md  ({time.perf_counter() - start:.1f} s)")
    if failed:
        print(f"{len(failed)} of the paper's claims do not hold on this run", file=sys.stderr)
    return 0
