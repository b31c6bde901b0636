"""Throughput of ``quadpayload campaign``: runs per second on 1 and 2 workers, the per-run
cost against one bare closed-loop simulation, and how it grows with the run's length, for
both state sources.

Step runs of 20 s simulated, 1 kHz physics, 250 Hz law, the mixed gain, the default box.
``estimate`` (the campaign's default): the vehicle's sensor models and the bridge's estimator
in the loop; ``truth``: the law on the plant's state (the compiled loop). Prints the
machine's load average and CPU steal beside every figure: the machine is shared, so a wall
time is only as good as the share of it the benchmark had; the CPU times hardly depend on it.

- bare: the paper's 20 s step through the closed loop alone, hybrid cable and envelope, no
  campaign machinery: :func:`simulate` (the Python loop), :func:`simulate_compiled` (the
  compiled loop truth campaigns use; the same trajectory bitwise) and, for ``estimate``,
  :func:`simulate` with the sensors and the estimator as its observer (``SensedState``) and
  :func:`simulate_on_estimate` (the compiled loop estimate campaigns use; the same
  trajectory bitwise); median of ``--repeat``.
- per run: ``campaign.run.fly`` in this process on plan entries (plant, law, reference,
  sensors and estimator built per run, the hybrid cable, the envelope check, the outcomes);
  runs that leave the envelope end early, so the box's mix matters; ``nominal`` is the same
  per-run path on the unperturbed sample (always the full 20 s).
- campaign: ``campaign.execute`` into a temporary directory (process start-up, scheduling,
  streaming rows to disk and the summary included, the report left out), for
  each worker count; runs/s, CPU per run (workers and parent) and the time 1,000 runs take
  at that rate and with whole CPUs.

Usage: ``.venv/bin/python benchmarks/campaign.py [--state-source estimate truth] [--runs N]
[--estimate-runs N] [--workers 1 2] [--repeat R]``
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

# As the CLI does (bridge/cli.py): a multi-threaded BLAS spends more on its threads than on
# the estimator's 23 x 23 products (measured: the compiled loop on the estimate 508 ms CPU
# per 20 s run with OpenBLAS's default threads, 337 ms with one).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.machine import cpu_steal_jiffies, steal_fraction  # noqa: E402

GOAL_RUNS = 1000
#: Wall time goals of 1,000 runs per state source, s (issue 17).
GOALS_S = {"estimate": 300.0, "truth": 120.0}


def _machine(before) -> str:
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    steal = steal_fraction(before, cpu_steal_jiffies())
    st = "n/a" if steal is None else f"{100 * steal:.0f} %"
    return f"load average {load}; CPU steal {st}; {os.cpu_count()} CPUs"


def _timed(fn, *args, **kwargs) -> tuple[float, float]:
    """(wall s, CPU s of this process) of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn(*args, **kwargs)
    return time.perf_counter() - w0, time.process_time() - c0


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200, help="runs per campaign (default 200)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeat", type=int, default=3, help="bare / per-run repeats")
    parser.add_argument(
        "--state-source", nargs="+", default=["estimate", "truth"], choices=("estimate", "truth")
    )
    parser.add_argument(
        "--estimate-runs",
        type=int,
        default=40,
        help="runs per campaign with the estimator (default 40)",
    )
    parser.add_argument(
        "--sample-runs",
        type=int,
        default=20,
        help="box samples flown in-process for the per-run mean (default 20)",
    )
    args = parser.parse_args()

    from quadpayload.bridge.analysis.campaign import build_box
    from quadpayload.bridge.analysis.closed_loop import (
        Envelope,
        SimConfig,
        simulate,
        simulate_compiled,
    )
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
    env = Envelope(0.8, 3.0)
    cfg = SimConfig(hybrid_cable=True)
    simulate(plant, law, ref, SimConfig(duration_s=0.1))  # compile / load the kernels
    simulate_compiled(plant, law, ref, SimConfig(duration_s=0.1), envelope=env)
    print(f"machine at start: {_machine(cpu_steal_jiffies())}")
    print("figures: wall time (CPU time of the process doing the work); the CPU time does not")
    print("depend on what else runs on the machine, the wall time does.")

    def median_of(fn, *a, **kw) -> tuple[float, float]:
        runs = [_timed(fn, *a, **kw) for _ in range(args.repeat)]
        return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)

    before = cpu_steal_jiffies()
    py_w, py_c = median_of(simulate, plant, law, ref, cfg, stop=env)
    co_w, co_c = median_of(simulate_compiled, plant, law, ref, cfg, envelope=env)
    print(f"bare closed loop, 20 s step (median of {args.repeat}): Python loop "
          f"{1e3 * py_w:.0f} ms ({1e3 * py_c:.0f} ms CPU), compiled loop {1e3 * co_w:.0f} ms "
          f"({1e3 * co_c:.0f} ms CPU, {py_c / co_c:.1f}x less); {_machine(before)}")  # fmt: skip

    box = build_box(af)
    for source in args.state_source:
        _bench_source(args, source, af, gains, plant, ref, env, cfg, box, mission, co_c)
    return 0


def _bench_source(args, source, af, gains, plant, ref, env, cfg, box, mission, co_c) -> None:
    """The per-run, run-length and campaign figures of one state source."""
    from quadpayload.bridge.analysis.campaign import Definition, create, execute
    from quadpayload.bridge.analysis.campaign.run import Setup, fly, sensors
    from quadpayload.bridge.analysis.campaign.sampling import plan
    from quadpayload.bridge.analysis.closed_loop import SimConfig
    from quadpayload.bridge.analysis.sensed_loop import simulate_on_estimate
    from quadpayload.bridge.control.law import LawConfig, TrackingLaw

    runs = args.runs if source == "truth" else args.estimate_runs
    goal_s = GOALS_S[source]
    print(f"-- state source {source}: {runs} runs per campaign")
    setup = Setup(af, gains, mission, SimConfig(), state_source=source)
    if source == "truth":
        bare_c = co_c
    else:  # the bare loop with the sensors and the estimator, Python and compiled
        realism, lag_s = sensors({})

        def bare(compiled: bool) -> None:
            law = TrackingLaw(gains.K, LawConfig(af.omega_max_rad_s))
            simulate_on_estimate(plant, plant, law, ref, cfg, realism, 1, envelope=env,
                                 motor_lag_s=lag_s, compiled=compiled)  # fmt: skip

        bare(True)
        figures = {}
        for compiled in (False, True):
            before = cpu_steal_jiffies()
            runs_b = [_timed(bare, compiled) for _ in range(args.repeat)]
            wall = statistics.median(r[0] for r in runs_b)
            figures[compiled] = (wall, statistics.median(r[1] for r in runs_b), _machine(before))
        (py_w, py_c, py_m), (bare_w, bare_c, bare_m) = figures[False], figures[True]
        print(f"bare closed loop with sensors + estimator, 20 s step (median of {args.repeat}): "
              f"Python loop (simulate with SensedState) {1e3 * py_w:.0f} ms "
              f"({1e3 * py_c:.0f} ms CPU; {py_m}); compiled loop (simulate_on_estimate) "
              f"{1e3 * bare_w:.0f} ms ({1e3 * bare_c:.0f} ms CPU, {py_c / bare_c:.1f}x less, "
              f"{bare_c / co_c:.1f}x the compiled truth loop; {bare_m})")  # fmt: skip

    def median_of(fn, *a, **kw) -> tuple[float, float]:
        runs_ = [_timed(fn, *a, **kw) for _ in range(args.repeat)]
        return statistics.median(r[0] for r in runs_), statistics.median(r[1] for r in runs_)

    # The campaign's own first samples, so the mean compares with its CPU per run.
    entries = plan(box, runs, 0, "lhs")[: max(args.sample_runs, args.repeat)]
    fly(setup, *entries[0])
    nominal = {"payload_mass_kg": af.payload_mass_kg}
    before = cpu_steal_jiffies()
    nom_w, nom_c = median_of(fly, setup, 0, 1, nominal)
    w0, c0 = time.perf_counter(), time.process_time()
    for e in entries:
        fly(setup, *e)
    box_w = (time.perf_counter() - w0) / len(entries)
    box_c = (time.process_time() - c0) / len(entries)
    print(f"per run in-process: nominal sample {1e3 * nom_w:.0f} ms ({1e3 * nom_c:.0f} ms CPU, "
          f"{nom_c / bare_c:.2f}x the bare loop), default box {1e3 * box_w:.0f} ms "
          f"({1e3 * box_c:.0f} ms CPU, mean of {len(entries)}: runs that leave the envelope "
          f"end early); {_machine(before)}")  # fmt: skip

    for length in (5.0, 10.0, 20.0):
        s = replace(setup, mission=replace(mission, duration_s=length))
        fly(s, 0, 1, nominal)
        w, c = _timed(fly, s, 0, 1, nominal)
        print(f"  nominal run of {length:4.0f} s: {1e3 * w:.0f} ms ({1e3 * c:.0f} ms CPU)")

    definition = Definition(label="mixed", runs=runs, seed=0, sampler="lhs", box=box,
                            mission=mission, state_source=source)  # fmt: skip
    rates = {}
    cpu_per_run = {}
    with tempfile.TemporaryDirectory() as tmp:
        for w in args.workers:
            out = Path(tmp) / f"w{w}"
            create(out, definition, af, gains)
            before = cpu_steal_jiffies()
            ch0, c0 = _children_cpu_s(), time.process_time()
            t0 = time.perf_counter()
            res = execute(out, "local", w, write_report=False)
            wall = time.perf_counter() - t0
            cpu = (_children_cpu_s() - ch0) + (time.process_time() - c0)
            rates[w] = res.done / wall
            cpu_per_run[w] = cpu / res.done
            s = res.summary
            # One worker runs in this process (no pool): against it, more workers show what the
            # pool, its pipes and the parent's share of the work cost per run.
            share = (
                "in this process, rows streamed to disk"
                if w == 1 or 1 not in cpu_per_run
                else f"{cpu_per_run[w] / cpu_per_run[1]:.2f}x the 1-worker run: the pool's share"
            )
            print(f"campaign, {w} worker(s): {res.done} runs in {wall:.1f} s = {rates[w]:.2f} "
                  f"runs/s; {1e3 * cpu_per_run[w]:.0f} ms CPU per run (workers and parent; "
                  f"{share}); "
                  f"{GOAL_RUNS} runs: {GOAL_RUNS / rates[w]:.0f} s at this rate, "
                  f"{GOAL_RUNS * cpu_per_run[w] / w:.0f} s with {w} whole CPU(s); "
                  f"success {100 * s['success_rate']:.1f} %; {_machine(before)}")  # fmt: skip
    if len(rates) > 1:
        lo, hi = min(rates), max(rates)
        print(f"scaling {lo} -> {hi} workers: {rates[hi] / rates[lo]:.2f}x runs/s")
    best = max(rates.values())
    w_max = max(rates)
    verdict = "met" if GOAL_RUNS / best <= goal_s else "NOT met"
    print(f"goal {GOAL_RUNS} runs in <= {goal_s:.0f} s ({source} state): {verdict} at the measured "
          f"rate ({GOAL_RUNS / best:.0f} s); with {w_max} whole CPUs "
          f"{GOAL_RUNS * cpu_per_run[w_max] / w_max:.0f} s")  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
