"""Wall time of the whole ``quadpayload paper`` run, and where it goes.

Runs the real command (a fresh interpreter, imports, three syntheses, three 20 s step
simulations, the star, figures and report) ``--repeat`` times into a temporary directory
and prints the wall times, their median, the per-stage breakdown of the last run (from its
metrics.json) and whether the 20 s goal is met.

Usage: ``.venv/bin/python benchmarks/paper.py [--repeat N]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_S = 20.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="number of runs (default 3)")
    args = parser.parse_args()
    exe = Path(sys.executable).with_name("quadpayload")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "quadpayload.bridge.cli"]
    walls = []
    cpus = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            out = Path(tmp) / f"run{i}"
            ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            proc = subprocess.run(
                [*cmd, "paper", "--out", str(out)], capture_output=True, text=True, timeout=600
            )
            walls.append(time.perf_counter() - t0)
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(ru1.ru_utime - ru0.ru_utime + ru1.ru_stime - ru0.ru_stime)
            if proc.returncode != 0:
                print(proc.stderr, file=sys.stderr)
                return proc.returncode
            print(f"run {i + 1}: {walls[-1]:.2f} s wall, {cpus[-1]:.2f} s CPU (user + system)")
        timings = json.loads((out / "metrics.json").read_text())["timings_s"]
    med = statistics.median(walls)
    print(
        f"quadpayload paper: median {med:.2f} s, min {min(walls):.2f} s, max {max(walls):.2f} s "
        f"over {len(walls)} runs (goal <= {GOAL_S:g} s: {'met' if med <= GOAL_S else 'NOT met'})"
    )
    # On a shared machine the wall time grows with other people's load; the CPU time is
    # what the run itself costs, roughly its wall time on an idle machine (the run is
    # mostly one thread; file writes are small).
    print(f"CPU time: median {statistics.median(cpus):.2f} s")
    print("last run, by stage [s]: " + ", ".join(f"{k} {v:.2f}" for k, v in timings.items()))
    inside = sum(timings.values())
    print(
        f"  stages {inside:.2f} s; interpreter start, imports and JIT cache loads "
        f"{walls[-1] - inside:.2f} s"
    )
    try:
        load = os.getloadavg()
        print(f"load average at the end: {load[0]:.2f} (1 min) on {os.cpu_count()} CPUs")
    except OSError:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
