"""``quadpayload synth``: design a gain (H2, H-infinity, mixed, LQR) and write gains.json."""

from __future__ import annotations

import argparse
import sys

from quadpayload.bridge.control.gains_file import DESIGNS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", metavar="FILE", help=".params file (default: shipped airframe)")
    parser.add_argument(
        "--design",
        required=True,
        choices=DESIGNS,
        help="which controller to synthesize",
    )
    parser.add_argument(
        "--config",
        metavar="TOML",
        help="design configuration (default: bridge/control/designs/default.toml values)",
    )
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--gamma", type=float, help="H-infinity bound (hinf, mixed)")
    g.add_argument("--min-gamma", action="store_true", help="hinf: minimize gamma")
    parser.add_argument("--solver", default="CLARABEL", help="CLARABEL (default) or SCS")
    parser.add_argument("-o", "--output", metavar="FILE", help="write the gains JSON here")
    parser.add_argument(
        "--plant",
        choices=("motors", "rates"),
        default="motors",
        help="design for rotor-speed commands (default) or for body-rate + thrust setpoints "
        "through PX4's rate loop (SET_ATTITUDE_TARGET; default config designs/rates.toml)",
    )
    parser.add_argument(
        "--motor-tau",
        type=float,
        metavar="S",
        help="--plant rates: rotor time constant to design for, s (default 0.02)",
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    if args.plant == "rates":
        from quadpayload.bridge.commands.synth_rates import run_rates

        return run_rates(args)

    from quadpayload.bridge.control.design import load_design_config
    from quadpayload.bridge.control.synthesis import synthesize
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe

    airframe = Airframe.from_file(args.params or DEFAULT_PARAMS_PATH)
    config = load_design_config(args.config)
    res = synthesize(
        args.design,
        airframe,
        config,
        gamma=args.gamma,
        min_gamma=args.min_gamma,
        solver=args.solver,
    )
    out = sys.stdout
    out.write(f"design: {res.design}   airframe: {args.params or DEFAULT_PARAMS_PATH}\n")
    out.write(f"airframe hash: {res.airframe_hash[:16]}...\n")
    out.write(f"{'norm':<8}{'LMI bound':>14}{'achieved':>14}\n")
    for norm, label in (("h2", "H2"), ("hinf", "Hinf")):
        b = res.bounds[norm]
        out.write(f"{label:<8}{'-' if b is None else f'{b:.6g}':>14}{res.achieved[norm]:>14.6g}\n")
    cb = res.constraint_bounds
    out.write(
        f"max |du_i| over the ellipsoid (alpha = {cb['alpha']:.4g}): "
        + ", ".join(f"{v:.1f}" for v in cb["inputs_rad_s"])
        + f" rad/s (limit {cb['input_max_rad_s']:g}, "
        + ("enforced" if cb["enforced"] else "not enforced")
        + ")\n"
    )
    for name, v in cb["outputs"].items():
        out.write(f"max |{name}| over the ellipsoid: {v:.4g} (limit {cb['output_max'][name]:g})\n")
    poles = np.sort_complex(res.poles)
    out.write(f"closed-loop poles (slowest real part {poles.real.max():.4g} 1/s):\n")
    for i in range(0, len(poles), 4):
        out.write(
            "  " + "  ".join(f"{p.real:9.4f}{p.imag:+9.4f}j" for p in poles[i : i + 4]) + "\n"
        )
    s = res.solver
    out.write(
        f"solver: {s['name']} ({s['status']}), canonicalize {s['canonicalize_s']:.3f} s, "
        f"solve {s['solve_s']:.3f} s, total {s['total_s']:.3f} s, "
        f"cond(X) {s['cond_X']:.3g}\n"
    )
    if args.output:
        res.save(args.output)
        out.write(f"wrote {args.output}\n")
    return 0
