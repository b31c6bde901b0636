"""Throughput of ``quadpayload campaign``: runs per second on 1 and 2 workers, the per-run
cost against one bare closed-loop simulation, and how it grows with the run's length.

Step runs of 20 s simulated, 1 kHz physics, 250 Hz law, the mixed gain, the default box
(truth state). Prints the machine's load average and CPU steal beside every figure: the
machine is shared, so a figure is only as good as the share of it the benchmark had.

- bare: :func:`bridge.closed_loop.simulate` of the paper's 20 s step, taut plant, no
  campaign machinery (median of ``--repeat``).
- per run: :func:`bridge.campaign.run.fly` in this process on plan entries (plant, law and
  reference built per run, the hybrid cable, the envelope check, the outcomes); runs that
  leave the envelope end early, so the box's mix matters; ``nominal`` is the same per-run
  path on the unperturbed sample (always the full 20 s).
- campaign: :func:`bridge.campaign.execute` into a temporary directory (process start-up,
  scheduling, streaming rows to disk and the summary included, the report left out), for
  each worker count; runs/s and the time 1,000 runs would take at that rate.

Usage: ``.venv/bin/python benchmarks/campaign.py [--runs N] [--workers 1 2] [--repeat R]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import cpu_steal_jiffies, steal_fraction  # noqa: E402

GOAL_RUNS, GOAL_S = 1000, 120.0


def _machine(before) -> str:
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    steal = steal_fraction(before, cpu_steal_jiffies())
    st = "n/a" if steal is None else f"{100 * steal:.0f} %"
    return f"load average {load}; CPU steal {st}; {os.cpu_count()} CPUs"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200, help="runs per campaign (default 200)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeat", type=int, default=3, help="bare / per-run repeats")
    args = parser.parse_args()

    from quadpayload.bridge.analysis.campaign import Definition, build_box, create, execute
    from quadpayload.bridge.analysis.campaign.run import Setup, fly
    from quadpayload.bridge.analysis.campaign.sampling import plan
    from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
    from quadpayload.bridge.control.law import LawConfig, TrackingLaw
    from quadpayload.bridge.control.reference import StepReference
    from quadpayload.bridge.control.synthesis import synthesize
    from quadpayload.bridge.flight.mission import MissionSpec
    from quadpayload.firmware_params import Airframe
    from quadpayload.sim.plant.model import Plant

    af = Airframe.paper()
    gains = synthesize("mixed", af)
    plant = Plant.from_airframe(af)
    mission = MissionSpec(kind="step", step_at_s=0.0, duration_s=20.0)
    ref = StepReference(plant, target_m=(-1.0, 1.0, 1.0), duration_s=20.0)
    law = TrackingLaw(gains.K, LawConfig(af.omega_max_rad_s))
    simulate(plant, law, ref, SimConfig(duration_s=0.1))  # compile / load the kernels
    print(f"machine at start: {_machine(cpu_steal_jiffies())}")

    before = cpu_steal_jiffies()
    bare = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        simulate(plant, law, ref, SimConfig())
        bare.append(time.perf_counter() - t0)
    t_bare = statistics.median(bare)
    print(f"bare closed loop, 20 s step: {1e3 * t_bare:.0f} ms (median of {args.repeat}); "
          f"{_machine(before)}")  # fmt: skip

    box = build_box(af)
    setup = Setup(af, gains.K, mission, SimConfig())
    entries = plan(box, max(20, args.repeat), 0, "lhs")
    fly(setup, *entries[0])
    nominal = {"payload_mass_kg": af.payload_mass_kg}
    before = cpu_steal_jiffies()
    t_nom = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        fly(setup, 0, 1, nominal)
        t_nom.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    for e in entries:
        fly(setup, *e)
    t_box = (time.perf_counter() - t0) / len(entries)
    tn = statistics.median(t_nom)
    print(f"per run in-process: nominal sample {1e3 * tn:.0f} ms ({tn / t_bare:.2f}x bare), "
          f"default box {1e3 * t_box:.0f} ms (mean of {len(entries)}, "
          f"{t_box / t_bare:.2f}x bare); {_machine(before)}")  # fmt: skip

    for length in (5.0, 10.0, 20.0):
        s = replace(setup, mission=replace(mission, duration_s=length))
        fly(s, 0, 1, nominal)
        t0 = time.perf_counter()
        fly(s, 0, 1, nominal)
        print(f"  run length {length:4.0f} s: {1e3 * (time.perf_counter() - t0):.0f} ms")

    definition = Definition(label="mixed", runs=args.runs, seed=0, sampler="lhs", box=box,
                            mission=mission)  # fmt: skip
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for w in args.workers:
            out = Path(tmp) / f"w{w}"
            create(out, definition, af, gains)
            before = cpu_steal_jiffies()
            t0 = time.perf_counter()
            res = execute(out, "local", w, write_report=False)
            wall = time.perf_counter() - t0
            rates[w] = res.done / wall
            s = res.summary
            print(f"campaign, {w} worker(s): {res.done} runs in {wall:.1f} s = {rates[w]:.2f} "
                  f"runs/s ({1e3 * wall / res.done:.0f} ms per run, "
                  f"{w * wall / res.done / t_bare:.2f}x bare per worker); "
                  f"{GOAL_RUNS} runs would take {GOAL_RUNS / rates[w]:.0f} s; "
                  f"success {100 * s['success_rate']:.1f} %; {_machine(before)}")  # fmt: skip
    if len(rates) > 1:
        lo, hi = min(rates), max(rates)
        print(f"scaling {lo} -> {hi} workers: {rates[hi] / rates[lo]:.2f}x")
    best = max(rates.values())
    verdict = "met" if GOAL_RUNS / best <= GOAL_S else "NOT met"
    print(
        f"goal {GOAL_RUNS} runs in <= {GOAL_S:.0f} s (truth state): {verdict} "
        f"({GOAL_RUNS / best:.0f} s at the best rate)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
