"""``quadpayload campaign``: a Monte Carlo robustness campaign over what varies in flight.

Modes: a new campaign (``--design ... --runs N --out DIR``), ``--resume DIR`` (finish an
interrupted one), ``--replay DIR RUN_ID`` (one run's trajectory and figures), ``--compare
DIR_A DIR_B`` (two designs on the same samples), ``--list-parameters``.
"""

from __future__ import annotations

import argparse
import math
import sys

#: The paper's designs, synthesized here (with ``--config``); ``robust-mixed`` and any other
#: flight design come from :func:`quadpayload.bridge.control.flight_designs.synthesize_named`.
PAPER_DESIGNS = ("mixed", "hinf", "h2", "lqr")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--resume", metavar="DIR", help="finish the campaign in DIR")
    mode.add_argument("--replay", nargs=2, metavar=("DIR", "RUN_ID"),
                      help="fly one run of DIR again: trajectory.csv and figures in "
                      "DIR/replay/run_<RUN_ID>")  # fmt: skip
    mode.add_argument(
        "--compare",
        nargs=2,
        metavar=("DIR_A", "DIR_B"),
        help="two campaigns on the same samples side by side",
    )
    mode.add_argument(
        "--list-parameters",
        action="store_true",
        help="print the parameters a campaign varies and their default ranges",
    )
    parser.add_argument("--design", metavar="NAME|FILE",
                        help="robust-mixed, mixed, hinf, h2, lqr (made for the nominal "
                        "airframe) or a gains JSON file from quadpayload synth")  # fmt: skip
    parser.add_argument("--params", metavar="FILE", help="nominal .params file (default: shipped)")
    parser.add_argument("--prefilter", action="store_true",
                        help="fly the law behind the set-point prefilter, as fly does by default "
                        "(default here: the paper's set-point jump, as the results in "
                        "docs/campaign.md)")  # fmt: skip
    parser.add_argument("--config", metavar="TOML", help="design configuration for a named design")
    parser.add_argument("--runs", type=int, default=100, metavar="N", help="runs (default 100)")
    parser.add_argument(
        "--seed", type=int, default=0, metavar="S", help="campaign seed (default 0)"
    )
    parser.add_argument("--out", metavar="DIR", help="campaign directory (new)")
    parser.add_argument(
        "--mission",
        default="step",
        metavar="step|star|FILE",
        help="the paper's 20 s step (default), the star, or a JSON mission file",
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", help="length of a step mission, s (default 20)"
    )
    parser.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help="override a parameter's range (NAME=V holds it at V); repeatable",
    )
    parser.add_argument(
        "--sampler",
        default="lhs",
        choices=("random", "lhs", "sobol"),
        help="seeded uniform, Latin hypercube (default) or scrambled Sobol",
    )
    parser.add_argument(
        "--workers", type=int, metavar="N", help="worker processes (default: the CPU count)"
    )
    parser.add_argument("--scheduler", default="local", metavar="local|dask|ADDRESS",
                        help="local processes (default), a Dask LocalCluster, or the address of "
                        "a Dask scheduler (tcp://host:8786)")  # fmt: skip
    parser.add_argument(
        "--state-source",
        default="estimate",
        choices=("estimate", "truth"),
        help="what the law reads: the estimator's state from the vehicle's sensor models "
        "(default) or the plant's true state (faster)",
    )
    parser.add_argument(
        "--control-rate", type=float, default=250.0, metavar="HZ", help="law rate, Hz (default 250)"
    )
    parser.add_argument(
        "--physics-rate",
        type=float,
        default=1000.0,
        metavar="HZ",
        help="RK4 physics rate, Hz (default 1000)",
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        default=0.05,
        metavar="M",
        help="success: within this of the reference over the last 2 s, m",
    )
    parser.add_argument(
        "--max-tilt",
        type=float,
        metavar="DEG",
        help="safety limit on the tilt, deg (default: fly's, 45.8)",
    )
    parser.add_argument(
        "--max-saturation",
        type=float,
        default=0.5,
        metavar="S",
        help="longest allowed rotor saturation, s (default 0.5)",
    )


class _Progress:
    """A bar on a terminal, else one line per 10 %."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self.last_decile = 0

    def __call__(self, done: int, total: int) -> None:
        frac = done / total if total else 1.0
        if self.tty:
            width = 30
            bar = "#" * int(frac * width)
            self.stream.write(f"\r[{bar:<{width}}] {done}/{total} runs")
            if done == total:
                self.stream.write("\n")
            self.stream.flush()
            return
        decile = int(frac * 10)
        if decile > self.last_decile:
            self.last_decile = decile
            print(f"quadpayload campaign: {done}/{total} runs ({100 * done // total} %)",
                  file=self.stream, flush=True)  # fmt: skip


def _load_gains(args, airframe):
    from pathlib import Path

    from quadpayload.bridge.analysis.campaign import CampaignError
    from quadpayload.bridge.control.augmented_gains import load_gains
    from quadpayload.bridge.control.design import load_design_config
    from quadpayload.bridge.control.flight_designs import FLIGHT_DESIGNS, synthesize_named
    from quadpayload.bridge.control.synthesis import synthesize

    if args.design in PAPER_DESIGNS:
        return synthesize(args.design, airframe, load_design_config(args.config))
    if args.design in FLIGHT_DESIGNS:
        if args.config:
            raise CampaignError(
                f"--config applies to {', '.join(PAPER_DESIGNS)}, not {args.design}"
            )
        return synthesize_named(args.design, airframe)
    if args.config:
        raise CampaignError("--config applies to a named design, not to a gains file")
    path = Path(args.design)
    if not path.exists():
        raise CampaignError(
            f"--design {args.design}: neither a design name ({', '.join(FLIGHT_DESIGNS)}) nor "
            "a gains file"
        )
    gains = load_gains(path)
    if gains.airframe_hash != airframe.params_hash():
        raise CampaignError(
            f"--design {path}: the gains were made for another airframe than --params "
            f"({gains.airframe_hash[:12]} vs {airframe.params_hash()[:12]})"
        )
    return gains


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from pathlib import Path

    from quadpayload.bridge.analysis.campaign import (
        PARAMETERS,
        PENDING,
        CampaignError,
        Criteria,
        Definition,
        build_box,
    )
    from quadpayload.bridge.analysis.campaign import session as cs
    from quadpayload.bridge.analysis.campaign.schedulers import check_scheduler, default_workers
    from quadpayload.bridge.flight.mission import MissionSpec
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe

    out = sys.stdout
    if args.list_parameters:
        af = Airframe.from_file(args.params or DEFAULT_PARAMS_PATH)
        for p in PARAMETERS:
            lo, hi = p.default_range(af)
            out.write(f"{p.name:<20} {lo:>10.4g} {hi:>10.4g}   {p.description}\n")
        for name, needs in PENDING.items():
            out.write(f"{name:<20} {'-':>10} {'-':>10}   not yet: needs {needs}\n")
        return 0
    if args.compare:
        _, text = cs.compare(*args.compare)
        out.write(text)
        return 0
    if args.replay:
        directory, run_id = args.replay
        try:
            rid = int(run_id)
        except ValueError:
            raise CampaignError(f"--replay: RUN_ID must be an integer, got {run_id!r}") from None
        dest, row, same = cs.replay(directory, rid)
        verdict = "success" if row["success"] else f"failure ({row['failure']})"
        check = {
            True: "matches runs.csv",
            False: "DIFFERS from runs.csv",
            None: "not in runs.csv yet",
        }
        out.write(f"run {rid}: {verdict}, final error {row['final_error_m']:.4g} m; "
                  f"{check[same]}; wrote {dest}\n")  # fmt: skip
        return 0 if same is not False else 1

    workers = args.workers if args.workers is not None else default_workers()
    check_scheduler(args.scheduler, workers)
    progress = _Progress(sys.stderr)
    if args.resume:
        directory = args.resume
    else:
        if not args.design or not args.out:
            raise CampaignError("a new campaign needs --design and --out (or --resume DIR)")
        airframe = Airframe.from_file(args.params or DEFAULT_PARAMS_PATH)
        box = build_box(airframe, args.vary)
        if args.mission == "step":  # the paper's step: the jump at t = 0, 20 s
            mission = MissionSpec(kind="step", step_at_s=0.0, duration_s=20.0)
        else:  # fly's star, or a mission file as fly reads it
            mission = MissionSpec.from_arg(args.mission)
        if args.duration is not None:
            if mission.kind != "step":
                raise CampaignError("--duration applies to step missions only")
            mission = replace(mission, duration_s=args.duration)
        criteria = Criteria(tolerance_m=args.tolerance, max_saturation_s=args.max_saturation)
        if args.max_tilt is not None:
            criteria = replace(criteria, max_tilt_rad=math.radians(args.max_tilt))
        definition = Definition(label=args.design, runs=args.runs, seed=args.seed,
                                sampler=args.sampler, box=box, mission=mission,
                                control_rate_hz=args.control_rate,
                                physics_rate_hz=args.physics_rate, criteria=criteria,
                                state_source=args.state_source,
                                prefilter=args.prefilter)  # fmt: skip
        directory = Path(args.out)
        if (directory / "campaign.json").exists():
            raise CampaignError(f"{directory} already holds a campaign; use --resume {directory}")
        gains = _load_gains(args, airframe)
        cs.create(directory, definition, airframe, gains)
    try:
        result = cs.execute(directory, args.scheduler, workers, progress)
    except KeyboardInterrupt:
        camp = cs.Campaign.open(directory)
        done = len(camp.rows())
        print(f"quadpayload campaign: interrupted; {done} of {camp.definition.runs} runs kept in "
              f"{directory}; finish with: quadpayload campaign --resume {directory}",
              file=sys.stderr)  # fmt: skip
        return 130
    s = result.summary
    lo, hi = s["success_ci"]
    rate = s["success_rate"]
    out.write(f"{s['succeeded']} of {s['runs']} runs succeeded: {100 * rate:.1f} % "
              f"(95 % CI {100 * lo:.1f} .. {100 * hi:.1f} %) in {result.wall_s:.1f} s on "
              f"{s['scheduler']} x {workers}; report: {Path(directory) / 'report.md'}\n"
              )  # fmt: skip
    return 0
