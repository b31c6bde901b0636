"""``quadpayload linearize``: hover equilibrium and A (16x16), B (16x4) in paper order."""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", metavar="FILE", help=".params file (default: shipped airframe)")
    parser.add_argument(
        "--json",
        action="store_true",
        help='print {"x0", "u0", "A", "B"} as JSON (paper state order)',
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe
    from quadpayload.sim.plant.model import Plant, linearize
    from quadpayload.sim.plant.state import STATE_NAMES

    airframe = Airframe.from_file(args.params or DEFAULT_PARAMS_PATH)
    lin = linearize(Plant.from_airframe(airframe))
    if args.json:
        json.dump(lin.to_dict(), sys.stdout)
        sys.stdout.write("\n")
        return 0
    out = sys.stdout
    out.write(f"airframe: {args.params or DEFAULT_PARAMS_PATH}\n")
    out.write("hover rotor speeds u0 [rad/s]: " + ", ".join(f"{w:.2f}" for w in lin.u0) + "\n")
    out.write("nonzero entries of A (row, column, 1-based, paper state order):\n")
    for i, j in zip(*np.nonzero(lin.A), strict=True):
        out.write(
            f"  A[{i + 1:2d},{j + 1:2d}]  d({STATE_NAMES[i]})/d({STATE_NAMES[j]}) = "
            f"{lin.A[i, j]:+.4g}\n"
        )
    out.write("nonzero entries of B:\n")
    for i, j in zip(*np.nonzero(lin.B), strict=True):
        out.write(
            f"  B[{i + 1:2d},{j + 1}]  d({STATE_NAMES[i]})/d(w{j + 1}) = {lin.B[i, j]:+.4g}\n"
        )
    return 0
