"""``quadpayload demo``: the main job.

Until the bridge and the simulated vehicle exist, it prints the hover linearization.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", metavar="FILE", help=".params file (default: shipped airframe)")


def run(args: argparse.Namespace) -> int:
    from bridge.commands import linearize

    args.json = False
    return linearize.run(args)
