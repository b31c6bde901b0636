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
    parser.add_argument(
        "--robust",
        action="store_true",
        help="polytopic design over the [robust] box of the config (default box: payload "
        "0.5-1.5x, cable 0.7-1.3x, rotor lag 10-60 ms); implies the rotor model",
    )
    parser.add_argument(
        "--rotor-lag", type=float, metavar="S", help="design on rotors with this lag (s)"
    )
    parser.add_argument("--delay", type=float, metavar="S", help="loop delay in the model (s)")
    parser.add_argument(
        "--control-rate", type=float, metavar="HZ", help="law rate in the model (its hold)"
    )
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
    config = _with_overrides(config, args)
    if args.robust or not config.model.is_nominal or config.robust is not None:
        return _run_augmented(args, airframe, config)
    res = synthesize(
        args.design,
        airframe,
        config,
        gamma=args.gamma,
        min_gamma=args.min_gamma,
        solver=args.solver,
    )
    # Margins of the paper's law on the paper's model (ideal rotors, no delay), computed
    # independently of the synthesis and written into the gains file.
    import dataclasses

    from quadpayload.bridge.control.robust import certify_margins

    res = dataclasses.replace(res, margins=certify_margins(res.K, config.model, airframe, None))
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
    g = res.margins
    out.write(
        f"margins (ideal rotors, no delay): rotor lag up to {g['rotor_lag_s'] * 1e3:.1f} ms, "
        f"loop delay up to {g['delay_s'] * 1e3:.1f} ms, disk {_db(g['disk_gain_db'])} / "
        f"{g['disk_phase_deg']:.1f} deg per rotor\n"
    )
    if args.output:
        res.save(args.output)
        out.write(f"wrote {args.output}\n")
    return 0


def _db(v) -> str:
    return "inf dB" if v is None else f"{v:.2f} dB"


def _with_overrides(config, args: argparse.Namespace):
    """The configuration with --rotor-lag/--delay/--control-rate/--robust applied."""
    import dataclasses

    from quadpayload.bridge.control.design import Augmentation, RobustBox

    m = config.model
    model = Augmentation(
        rotor_lag_s=m.rotor_lag_s if args.rotor_lag is None else args.rotor_lag,
        delay_s=m.delay_s if args.delay is None else args.delay,
        control_rate_hz=m.control_rate_hz if args.control_rate is None else args.control_rate,
    )
    robust = config.robust if config.robust is not None or not args.robust else RobustBox()
    return dataclasses.replace(config, model=model, robust=robust)


def _run_augmented(args: argparse.Namespace, airframe, config) -> int:
    from quadpayload.bridge.control.errors import SynthesisError
    from quadpayload.bridge.control.robust import synthesize_augmented

    if args.solver.upper() != "CLARABEL":
        raise SynthesisError("augmented and robust designs are solved with CLARABEL only")
    if args.min_gamma and args.design != "hinf":
        raise SynthesisError("--min-gamma applies to the hinf design")
    res = synthesize_augmented(args.design, airframe, config, gamma=args.gamma)
    out = sys.stdout
    m = res.model
    out.write(
        f"design: {res.design} on the augmented model (rotor lag {m['rotor_lag_s'] * 1e3:g} ms, "
        f"delay {m['delay_s'] * 1e3:g} ms, control rate {m['control_rate_hz']} Hz; "
        f"{len(m['state_order'])} states)\n"
    )
    b = res.bounds
    fmt = lambda v: "-" if v is None else f"{v:.6g}"  # noqa: E731
    out.write(f"LMI bounds (every vertex): H2 {fmt(b['h2'])}  Hinf {fmt(b['hinf'])}\n")
    if res.robust is not None:
        out.write(
            f"{'payload x':>10}{'cable x':>9}{'tau ms':>8}{'H2':>10}{'Hinf':>10}{'max re':>9}\n"
        )
        for v in res.robust["vertices"]:
            p, a = v["parameters"], v["achieved"]
            out.write(
                f"{p['payload_mass_scale']:>10.3g}{p['cable_length_scale']:>9.3g}"
                f"{p['rotor_lag_s'] * 1e3:>8.3g}{a['h2']:>10.4g}{a['hinf']:>10.4g}"
                f"{a['spectral_abscissa']:>9.3g}\n"
            )
    g = res.margins
    out.write(
        f"margins ({g['rotor_source']}): rotor lag up to {g['rotor_lag_s'] * 1e3:.1f} ms, loop "
        f"delay up to {g['delay_s'] * 1e3:.1f} ms, disk {g['disk_gain_db']:.2f} dB / "
        f"{g['disk_phase_deg']:.1f} deg per rotor, all at once "
        f"{g['disk_all_at_once']['gain_db']:.2f} dB / "
        f"{g['disk_all_at_once']['phase_deg']:.1f} deg\n"
    )
    for key, what in (("vertices", "vertices"), ("grid", "grid points")):
        if key in g:
            out.write(
                f"stable at the {g[key]['points']} {what} (slowest real part "
                f"{g[key]['max_real_part']:.3g})\n"
            )
    s = res.solver
    out.write(
        f"solver: {s['name']} ({s['status']}), {s['vertices']} vertex(es), solve "
        f"{s['solve_s']:.2f} s, total {s['total_s']:.2f} s\n"
    )
    if args.output:
        res.save(args.output)
        out.write(f"wrote {args.output}\n")
    return 0
