"""``quadpayload log``: metrics table and paper-style figures of a flight's log directory."""

from __future__ import annotations

import argparse
import json
import math
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    summary = sub.add_parser("summary", help="print the metrics table of a log directory")
    summary.add_argument("dir", metavar="DIR", help="log directory (quadpayload fly --log DIR)")
    summary.add_argument("--json", action="store_true", help="print the metrics as JSON")
    summary.add_argument("--truth", metavar="VEHICLE.tlog",
                         help="score against the truth in the vehicle's own .tlog (quadpayload "
                         "sim --truth --log FILE): tracking from the true payload, and an "
                         "estimation block")  # fmt: skip
    plot = sub.add_parser("plot", help="draw the figures of a log directory as PNG files")
    plot.add_argument("dir", metavar="DIR", help="log directory (quadpayload fly --log DIR)")
    plot.add_argument("--out", metavar="OUTDIR", help="where to write them (default: DIR)")
    plot.add_argument("--truth", metavar="VEHICLE.tlog",
                      help="for a flight on the estimate: draw the truth of the vehicle's own "
                      ".tlog beside the estimate and its 3-sigma band")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from quadpayload.bridge.analysis import log_tools

    if args.log_command == "summary":
        summary = log_tools.summarize(args.dir, args.truth)
        if args.json:
            json.dump(_clean(summary), sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            sys.stdout.write(log_tools.format_table(summary))
        return 0
    from quadpayload.bridge.analysis.estimation_plot import plot_estimate

    for path in log_tools.plot(args.dir, args.out):
        print(path)
    paths, fractions = plot_estimate(args.dir, args.truth, args.out)
    for path in paths:
        print(path)
    if fractions:
        inside = ", ".join(f"{name} {100 * f:.1f} %" for name, f in fractions.items())
        print(f"truth within the 3-sigma band: {inside}", file=sys.stderr)
    return 0


def _clean(value):
    """NaN -> None (JSON has no NaN), through nested blocks."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return None if isinstance(value, float) and math.isnan(value) else value
