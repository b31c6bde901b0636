"""``quadpayload proxy``: a fault-injection UDP proxy between a vehicle and a bridge.

Example: the vehicle sends to 14541 (``--link udpout:127.0.0.1:14541``), the bridge listens
on 14540; 10 % loss and 20 ms jitter in both directions for at most 60 s::

    quadpayload proxy --listen 127.0.0.1:14541 --forward 127.0.0.1:14540 \\
        --loss 0.1 --jitter 20 --duration 60
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        metavar="HOST:PORT",
        required=True,
        help="where the client (e.g. the vehicle's udpout link) sends",
    )
    parser.add_argument(
        "--forward",
        metavar="HOST:PORT",
        required=True,
        help="where to forward (e.g. the bridge's udpin address)",
    )
    parser.add_argument(
        "--loss",
        type=float,
        default=0.0,
        metavar="P",
        help="probability a datagram is dropped (default 0)",
    )
    parser.add_argument(
        "--delay", type=float, default=0.0, metavar="MS", help="one-way delay, ms (default 0)"
    )
    parser.add_argument(
        "--jitter",
        type=float,
        default=0.0,
        metavar="MS",
        help="extra delay uniform in [0, MS] per datagram, ms (default 0)",
    )
    parser.add_argument(
        "--duplicate",
        type=float,
        default=0.0,
        metavar="P",
        help="probability a datagram is sent twice (default 0)",
    )
    parser.add_argument(
        "--reorder",
        type=float,
        default=0.0,
        metavar="P",
        help="probability a datagram is held back behind the next (default 0)",
    )
    parser.add_argument(
        "--corrupt",
        type=float,
        default=0.0,
        metavar="P",
        help="probability one bit of a datagram is flipped (default 0)",
    )
    parser.add_argument(
        "--cut-after",
        type=float,
        default=None,
        metavar="S",
        help="drop everything after S seconds (default: never)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, metavar="N", help="seed of the fault schedule (default 0)"
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=600.0,
        metavar="S",
        help="stop after S seconds (default 600)",
    )
    parser.add_argument(
        "--stats-json", metavar="FILE", help="write the per-direction counters here at exit"
    )


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    from quadpayload.bridge.tools.proxy import FaultProxy, FaultSpec, parse_address, stats_table

    spec = FaultSpec(
        loss=args.loss,
        delay_s=args.delay * 1e-3,
        jitter_s=args.jitter * 1e-3,
        duplicate=args.duplicate,
        reorder=args.reorder,
        corrupt=args.corrupt,
        cut_after_s=args.cut_after,
        seed=args.seed,
    )
    proxy = FaultProxy(
        parse_address(args.listen, "--listen"),
        parse_address(args.forward, "--forward"),
        spec,
        duration_s=args.duration,
    )
    host, port = proxy.listen_address
    print(
        f"quadpayload proxy: {host}:{port} -> {args.forward} for at most {args.duration:g} s",
        file=sys.stderr,
        flush=True,
    )
    try:
        proxy.run()
    except KeyboardInterrupt:
        pass
    finally:
        proxy.close()
        if args.stats_json:
            Path(args.stats_json).write_text(json.dumps(proxy.stats.as_dict(), indent=2) + "\n")
    print(stats_table(proxy.stats))
    return 0
