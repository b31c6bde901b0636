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
    plot = sub.add_parser("plot", help="draw the figures of a log directory as PNG files")
    plot.add_argument("dir", metavar="DIR", help="log directory (quadpayload fly --log DIR)")
    plot.add_argument("--out", metavar="OUTDIR", help="where to write them (default: DIR)")


def run(args: argparse.Namespace) -> int:
    from quadpayload.bridge.analysis import log_tools

    if args.log_command == "summary":
        summary = log_tools.summarize(args.dir)
        if args.json:
            clean = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                     for k, v in summary.items()}  # fmt: skip
            json.dump(clean, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            sys.stdout.write(log_tools.format_table(summary))
        return 0
    for path in log_tools.plot(args.dir, args.out):
        print(path)
    return 0
