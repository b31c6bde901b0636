"""``quadpayload params``: validate a .params file, or print the parameter schema table."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", help=".params file to check")
    parser.add_argument("--table", action="store_true", help="print the schema as Markdown")


def run(args: argparse.Namespace) -> int:
    from quadpayload.firmware_params import Airframe, read_params
    from quadpayload.firmware_params.schema import render_markdown_table

    if args.table or not args.file:
        sys.stdout.write(render_markdown_table())
        return 0
    pf = read_params(args.file)
    af = Airframe.from_params(pf.params)
    print(f"{args.file}: {len(pf.params)} parameters, valid; airframe hash {af.params_hash()[:16]}")
    return 0
