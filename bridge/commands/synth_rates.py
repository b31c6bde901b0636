"""``quadpayload synth --plant rates``: a certified design for body-rate + thrust setpoints."""

from __future__ import annotations

import argparse
import math
import sys


def run_rates(args: argparse.Namespace) -> int:
    """Synthesize on the rates plant (PX4's rate loop inside), certify, print, write."""
    from quadpayload.bridge.control.rate_plant import INPUT_NAMES
    from quadpayload.bridge.control.rates_synthesis import (
        DEFAULT_MOTOR_TAU_S,
        load_rates_config,
        synthesize_rates,
    )
    from quadpayload.firmware_params import (
        DEFAULT_PARAMS_PATH,
        Airframe,
        QuadPayloadError,
        RateLoopParams,
        read_params,
    )

    if getattr(args, "robust", False) or getattr(args, "delay", None) is not None:
        raise QuadPayloadError("--robust and --delay are for --plant motors; the rates design "
                               "takes the rotor lag (--rotor-lag or --motor-tau) only")  # fmt: skip
    tau = args.motor_tau if args.motor_tau is not None else getattr(args, "rotor_lag", None)
    tau = DEFAULT_MOTOR_TAU_S if tau is None else tau
    if not (math.isfinite(tau) and 0.0 <= tau <= 1.0):
        raise QuadPayloadError(f"--motor-tau (rotor lag) must be within 0 .. 1 s, got {tau:g}")
    path = args.params or DEFAULT_PARAMS_PATH
    params = read_params(path).params
    airframe = Airframe.from_params(params)
    rates = RateLoopParams.from_params(params)
    config = load_rates_config(args.config)
    rd = synthesize_rates(args.design, airframe, rates, tau, config, gamma=args.gamma,
                          min_gamma=args.min_gamma, solver=args.solver)  # fmt: skip
    res, cert = rd.result, rd.certificate
    out = sys.stdout
    out.write(f"design: {res.design} on the rates plant   airframe: {path}\n")
    out.write(f"airframe hash: {res.airframe_hash[:16]}...\n")
    out.write("rate loop: PX4 MC_*RATE_* / THR_MDL_FAC from the parameters, rotor lag "
              f"{1e3 * tau:g} ms; equivalent lags roll, pitch, yaw "
              + ", ".join(f"{1e3 * t:.1f}" for t in rd.rate_tau_s)
              + f" ms; hover thrust {rd.hover_thrust:.3f}\n")  # fmt: skip
    out.write(f"{'norm':<8}{'LMI bound':>14}{'design model':>14}{'full model':>14}\n")
    for norm, label in (("h2", "H2"), ("hinf", "Hinf")):
        b = res.bounds[norm]
        out.write(f"{label:<8}{'-' if b is None else f'{b:.6g}':>14}"
                  f"{res.achieved[norm]:>14.6g}{cert['achieved'][norm]:>14.6g}\n")  # fmt: skip
    out.write(f"full closed loop (PX4's rate loop inside): slowest pole "
              f"{cert['abscissa']:.4g} 1/s\n")  # fmt: skip
    out.write(f"{'input':<8}{'min|1+L|':>10}{'phase m.':>10}{'gain m. up':>12}"
              f"{'gain m. down':>14}\n")  # fmt: skip
    for name in INPUT_NAMES:
        m = cert["margins"][name]
        out.write(f"{name:<8}{m['min_return_difference']:>10.3f}"
                  f"{m['phase_margin_deg']:>9.1f}\u00b0{m['gain_margin_up']:>12.3g}"
                  f"{m['gain_margin_down']:>14.3g}\n")  # fmt: skip
    out.write(f"certified: closed loop stable, every input's min |1 + L| >= "
              f"{cert['min_return_difference']:g}\n")  # fmt: skip
    if args.output:
        rd.save(args.output)
        out.write(f"wrote {args.output}\n")
    return 0
