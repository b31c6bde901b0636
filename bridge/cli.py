"""``quadpayload``: one command line for both sides (vehicle and bridge).

Each subcommand lives in its own module under :mod:`quadpayload.bridge.commands` exposing
``add_arguments(parser)`` and ``run(args) -> int``. Those modules import their heavy
dependencies inside ``run`` so that ``quadpayload --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# One BLAS thread unless the user asks for more, set before numpy loads OpenBLAS: the control
# loop's small matrix functions (a 4 x 4 or 16 x 16 expm per step when its steps vary, as on
# the estimate in real time) took 5-25 ms each with OpenBLAS's threads spinning on a loaded
# 2-core machine, 30 us on one thread; the vehicle's loop alike. The heavy work (synthesis,
# campaigns) runs in solvers and process pools that do not depend on BLAS threads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from quadpayload.firmware_params import QuadPayloadError  # noqa: E402 - after the BLAS setting

#: name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "campaign": (
        "quadpayload.bridge.commands.campaign",
        "Monte Carlo robustness campaign: success rate, where it fails, on many workers",
    ),
    "demo": (
        "quadpayload.bridge.commands.demo",
        "the main job: a demonstration on the simulated vehicle",
    ),
    "fly": (
        "quadpayload.bridge.commands.fly",
        "the companion bridge: fly a mission on a PX4/MAVLink vehicle",
    ),
    "linearize": (
        "quadpayload.bridge.commands.linearize",
        "print the hover equilibrium and linearization",
    ),
    "log": (
        "quadpayload.bridge.commands.log",
        "metrics table and figures of a flight's log directory",
    ),
    "paper": (
        "quadpayload.bridge.commands.paper",
        "the paper's Section 4: step test, Figs. 3-7, star, report",
    ),
    "proxy": (
        "quadpayload.bridge.commands.proxy",
        "fault-injection UDP proxy: loss, delay, jitter, cut",
    ),
    "params": (
        "quadpayload.bridge.commands.params",
        "check a .params file, or print the parameter table",
    ),
    "synth": (
        "quadpayload.bridge.commands.synth",
        "synthesize H2 / H-infinity / mixed / LQR gains",
    ),
    "sim": (
        "quadpayload.bridge.commands.sim",
        "run the simulated PX4-like vehicle (MAVLink + physics)",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quadpayload",
        description="PX4/MAVLink bridge and simulated vehicle for a quadcopter carrying a "
        "cable-suspended payload.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args._module.run(args) or 0)
    except QuadPayloadError as exc:
        print(f"quadpayload {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # Output piped into a reader that stopped early (e.g. ``| head``): not an error.
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keep interpreter shutdown quiet
        return 0
    except KeyboardInterrupt:
        print(f"quadpayload {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
