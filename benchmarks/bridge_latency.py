"""Bridge loop latency against the simulated vehicle (two processes, loopback UDP).

For each state source (``--sources``: the estimate, ``fly``'s default, and the truth) and
control rate the simulated vehicle runs in real time (``quadpayload sim --realism R``, nominal
by default) and the bridge (``quadpayload fly --state-source S``) flies a short step; the
latency of every control step is read from the bridge's ``internals.csv``: from the arrival of
the telemetry message that triggered the step (ATTITUDE on the estimate, PAYLOAD_STATE on
the truth) to the motor command leaving, which on the estimate covers the fusion of what
arrived since the last step and the prediction to the command's instant. Prints median, p99
and max per source and rate, whether p99 stays under one control period, and the time a live
re-synthesis (mixed design, new payload mass) takes in a prepared worker process.

Usage::

    .venv/bin/python benchmarks/bridge_latency.py [--rates 250 500 1000] [--rt-priority 20]
        [--duration 4] [--sources estimate truth] [--realism nominal]
        [--design robust-mixed] [--gains-cache DIR] [--skip-resynthesis]

The machine's load matters (2 shared cores here): the load average is printed with the
figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._support import cli, free_udp_port, stop_process  # noqa: E402
from quadpayload.bridge.flight.internals_log import read_internals  # noqa: E402


def fly_once(
    rate_hz: float,
    duration_s: float,
    rt_priority: int,
    work: Path,
    vehicle_rt: int = 0,
    source: str = "estimate",
    realism: str = "nominal",
    design: str = "robust-mixed",
    gains_cache: str | None = None,
) -> dict:
    """One real-time flight at ``rate_hz`` on ``source``; the latency figures of its log."""
    port = free_udp_port()
    log_dir = work / f"{source}-rate{int(rate_hz)}"
    mission = work / "mission.json"
    mission.write_text(json.dumps({"kind": "step", "duration_s": duration_s}))
    sim = subprocess.Popen(
        cli(
            "sim",
            "--spawn",
            "hover",
            "--truth",
            "--realism",
            realism,
            "--link",
            f"udpout:127.0.0.1:{port}",
            *(["--rt-priority", str(vehicle_rt)] if vehicle_rt else []),
        ),  # fmt: skip
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=ROOT,
    )
    try:
        args = [
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--design",
            design,
            "--mission",
            str(mission),
            "--rate",
            f"{rate_hz:g}",
            "--log",
            str(log_dir),
            "--no-resynthesis",
            "--state-source",
            source,
            # Latency is measured here, not tracking: a 4 s step has not settled when it ends.
            "--arrival-tolerance",
            "3",
        ]
        if gains_cache is not None:
            args += ["--gains-cache", gains_cache]
        if rt_priority:
            args += ["--rt-priority", str(rt_priority)]
        res = subprocess.run(cli(*args), capture_output=True, text=True, timeout=300, cwd=ROOT)
    finally:
        stop_process(sim)
    if res.returncode != 0:
        lines = res.stderr.strip().splitlines() or ["(no output)"]
        return {"rate_hz": rate_hz, "source": source, "error": lines[-1]}
    d = read_internals(log_dir / "internals.csv")
    lat = d["latency_s"][np.isfinite(d["latency_s"])] * 1e3
    period_ms = 1e3 / rate_hz
    dt = np.diff(d["t_s"])
    return {
        "rate_hz": rate_hz,
        "source": source,
        "steps": int(len(lat)),
        "achieved_rate_hz": float(1.0 / np.median(dt)),
        "median_ms": float(np.median(lat)),
        "p99_ms": float(np.percentile(lat, 99)),
        "max_ms": float(lat.max()),
        "p99_under_period": bool(np.percentile(lat, 99) < period_ms),
    }


def resynthesis_time() -> dict:
    """Seconds for one live re-synthesis (mixed, QP_MASS_PAY 0.05 -> 0.08) in a prepared
    worker process, as ``quadpayload fly`` does it."""
    import dataclasses

    from quadpayload.bridge.flight.gains_cache import GainsCache, resynthesis_worker
    from quadpayload.firmware_params import Airframe

    af = Airframe.paper()
    t0 = time.monotonic()
    pool = resynthesis_worker("mixed", af)
    prepare = time.monotonic() - t0
    try:
        with tempfile.TemporaryDirectory() as d:
            heavier = dataclasses.replace(af, payload_mass_kg=0.08)
            t0 = time.monotonic()
            pool.submit(GainsCache(d).get, "mixed", heavier).result(timeout=300)
            took = time.monotonic() - t0
    finally:
        pool.shutdown()
    return {"prepare_s": prepare, "resynthesis_s": took}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[250.0, 500.0, 1000.0])
    parser.add_argument("--duration", type=float, default=4.0, help="mission length, s")
    parser.add_argument(
        "--rt-priority", type=int, default=0, help="pass --rt-priority N to the bridge (SCHED_FIFO)"
    )
    parser.add_argument(
        "--vehicle-rt-priority",
        type=int,
        default=0,
        help="pass --rt-priority N to the simulated vehicle",
    )
    parser.add_argument(
        "--sources", nargs="+", choices=("estimate", "truth"), default=["estimate", "truth"]
    )
    parser.add_argument("--realism", choices=("ideal", "nominal", "harsh"), default="nominal")
    parser.add_argument(
        "--design",
        default="robust-mixed",
        help="flight design (fly's default; lqr flew the estimate at nominal realism only "
        "sometimes: its model has no rotor lag)",
    )
    parser.add_argument(
        "--gains-cache", default=None, help="gains cache directory (default: fly's own)"
    )
    parser.add_argument("--skip-resynthesis", action="store_true")
    args = parser.parse_args()
    print(
        f"design {args.design}; load average before: {os.getloadavg()[0]:.2f} on "
        f"{os.cpu_count()} CPUs; "
        f"bridge priority: {f'SCHED_FIFO {args.rt_priority}' if args.rt_priority else 'normal'}"
    )
    rows = []
    with tempfile.TemporaryDirectory(prefix="qp-bench-") as work:
        for source, rate in ((s, r) for s in args.sources for r in args.rates):
            row = fly_once(
                rate, args.duration, args.rt_priority, Path(work), args.vehicle_rt_priority,
                source, args.realism, args.design, args.gains_cache,
            )  # fmt: skip
            rows.append(row)
            if "error" in row:
                print(f"{source:8s} {rate:7.0f} Hz  failed: {row['error']}")
                continue
            print(
                f"{source:8s} {rate:7.0f} Hz  steps {row['steps']:5d}"
                f"  achieved {row['achieved_rate_hz']:7.1f} Hz"
                f"  latency median {row['median_ms']:.3f} ms  p99 {row['p99_ms']:.3f} ms"
                f"  max {row['max_ms']:.3f} ms  p99 < period: {row['p99_under_period']}"
                f"  (realism {args.realism}; load {os.getloadavg()[0]:.2f})"
            )
    for source in args.sources:
        ok = [r["rate_hz"] for r in rows if r["source"] == source and r.get("p99_under_period")]
        print(
            f"{source}: highest rate with p99 under one period: {max(ok):g} Hz"
            if ok
            else f"{source}: no rate kept p99 under one period"
        )
    if not args.skip_resynthesis:
        r = resynthesis_time()
        print(
            f"live re-synthesis (mixed, worker process): prepare {r['prepare_s']:.2f} s, "
            f"re-synthesis {r['resynthesis_s']:.2f} s (goal: <= 2 s)"
        )
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
