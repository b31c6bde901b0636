"""Creating, running, resuming, finishing and replaying a campaign directory.

:func:`create` writes the definition, the gain and the plan (after everything has been
checked, so a refused campaign writes nothing); :func:`execute` runs what the table lacks on
a scheduler and streams each row to disk; :func:`finalize` sorts the table and writes
``summary.json``, ``report.md`` and the figures; :func:`replay` flies one run again and
writes its trajectory and figures.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.analysis.campaign import report, store
from quadpayload.bridge.analysis.campaign.run import Criteria, Setup, fly_task, fly_traced
from quadpayload.bridge.analysis.campaign.sampling import SAMPLERS, plan
from quadpayload.bridge.analysis.campaign.schedulers import check_scheduler, describe, run_tasks
from quadpayload.bridge.analysis.campaign.space import PENDING, Box, CampaignError
from quadpayload.bridge.analysis.closed_loop import SimConfig
from quadpayload.bridge.control.augmented_gains import load_gains
from quadpayload.bridge.control.flight_designs import name_of
from quadpayload.bridge.flight.mission import MissionSpec
from quadpayload.firmware_params import Airframe, atomic_write_text

log = logging.getLogger(__name__)

STATE_SOURCES = ("estimate", "truth")

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class Definition:
    """What a campaign is (everything but where it runs).

    Attributes
    ----------
    label
        The design as the user named it (``mixed`` or a gains file).
    runs, seed, sampler, box
        The plan: how many runs, the campaign seed, the sampler and the box.
    mission
        The mission every run flies.
    control_rate_hz, physics_rate_hz
        Law and physics rates, Hz.
    criteria
        Success criteria.
    state_source
        What the law reads: ``estimate`` (the sensor models and the bridge's estimator in the
        loop, :mod:`quadpayload.bridge.analysis.sensed_loop`) or ``truth`` (the plant's state).
    prefilter
        The law behind the set-point prefilter (``fly``'s default) or not (the paper's jump).
    """

    label: str
    runs: int
    seed: int
    sampler: str
    box: Box
    mission: MissionSpec
    control_rate_hz: float = 250.0
    physics_rate_hz: float = 1000.0
    criteria: Criteria = dataclasses.field(default_factory=Criteria)
    state_source: str = "estimate"
    prefilter: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.runs, int) or self.runs < 1:
            raise CampaignError(f"--runs must be a positive integer, got {self.runs!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise CampaignError(f"--seed must be a non-negative integer, got {self.seed!r}")
        if self.sampler not in SAMPLERS:
            raise CampaignError(f"unknown sampler {self.sampler!r}; use {', '.join(SAMPLERS)}")
        if self.state_source not in STATE_SOURCES:
            raise CampaignError(
                f"unknown --state-source {self.state_source!r}; use {', '.join(STATE_SOURCES)}"
            )
        # Rates are checked the way the closed loop checks them.
        self.sim_config()

    def sim_config(self) -> SimConfig:
        from quadpayload.bridge.analysis.closed_loop import SimConfigError

        try:
            return SimConfig(
                physics_rate_hz=self.physics_rate_hz, control_rate_hz=self.control_rate_hz
            )
        except SimConfigError as exc:
            raise CampaignError(str(exc)) from None

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": store.FORMAT,
            "design": {"label": self.label},
            "runs": self.runs,
            "seed": self.seed,
            "sampler": self.sampler,
            "box": self.box.to_list(),
            "mission": dataclasses.asdict(self.mission),
            "sim": {
                "control_rate_hz": self.control_rate_hz,
                "physics_rate_hz": self.physics_rate_hz,
            },
            "criteria": dataclasses.asdict(self.criteria),
            "state_source": self.state_source,
            "prefilter": self.prefilter,
            "pending_parameters": dict(PENDING),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Definition:
        try:
            return cls(
                label=str(d["design"]["label"]),
                runs=int(d["runs"]),
                seed=int(d["seed"]),
                sampler=str(d["sampler"]),
                box=Box.from_list(d["box"]),
                mission=MissionSpec(**d["mission"]),
                control_rate_hz=float(d["sim"]["control_rate_hz"]),
                physics_rate_hz=float(d["sim"]["physics_rate_hz"]),
                criteria=Criteria(**d["criteria"]),
                state_source=str(d["state_source"]),
                prefilter=bool(d.get("prefilter", False)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, CampaignError):
                raise
            raise CampaignError(f"{store.DEFINITION}: malformed ({exc})") from None


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def create(out_dir: Path, definition: Definition, airframe: Airframe, gains: Any) -> None:
    """Write a new campaign directory (definition, gains, plan); refuses an existing one."""
    out_dir = Path(out_dir)
    if (out_dir / store.DEFINITION).exists():
        raise CampaignError(
            f"{out_dir} already holds a campaign; finish it with --resume {out_dir} or choose "
            "another --out"
        )
    if out_dir.exists() and not out_dir.is_dir():
        raise CampaignError(f"--out {out_dir} exists and is not a directory")
    entries = plan(definition.box, definition.runs, definition.seed, definition.sampler)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = definition.to_dict()
    data["design"].update({"design": name_of(gains), "airframe_hash": gains.airframe_hash})
    data["airframe"] = store.airframe_to_dict(airframe)
    data["airframe_hash"] = airframe.params_hash()
    data["created"] = _now()
    data["sessions"] = []
    gains.save(out_dir / store.GAINS)
    store.write_plan(out_dir, definition.box.names, entries)
    store.write_definition(out_dir, data)


@dataclass
class Campaign:
    """A campaign directory read back: definition, nominal airframe, gain, plan and rows."""

    out_dir: Path
    data: dict[str, Any]
    definition: Definition
    airframe: Airframe
    gains: Any  # DesignResult or AugmentedResult
    plan: list
    cols: list[str]

    @classmethod
    def open(cls, out_dir: str | Path) -> Campaign:
        out_dir = Path(out_dir)
        data = store.read_definition(out_dir)
        definition = Definition.from_dict(data)
        airframe = store.airframe_from_dict(data.get("airframe", {}))
        if airframe.params_hash() != data.get("airframe_hash"):
            raise CampaignError(
                f"{out_dir / store.DEFINITION}: the airframe does not match its hash"
            )
        try:
            gains = load_gains(out_dir / store.GAINS)
        except Exception as exc:  # GainsFileError: say which campaign it belongs to
            raise CampaignError(f"{out_dir}: {exc}") from None
        entries = store.read_plan(out_dir, definition.box.names)
        if len(entries) != definition.runs:
            raise CampaignError(
                f"{out_dir / store.PLAN}: {len(entries)} runs, expected {definition.runs}"
            )
        return cls(out_dir, data, definition, airframe, gains, entries,
                   store.columns(definition.box.names))  # fmt: skip

    def setup(self) -> Setup:
        d = self.definition
        return Setup(self.airframe, self.gains, d.mission, d.sim_config(), d.criteria,
                     d.prefilter, d.state_source)  # fmt: skip

    def rows(self) -> list[dict[str, Any]]:
        return store.read_runs(self.out_dir, self.cols)

    def remaining(self) -> list:
        done = {r["run_id"] for r in self.rows()}
        return [e for e in self.plan if e[0] not in done]


@dataclass(frozen=True)
class SessionResult:
    """What one :func:`execute` did."""

    ran: int
    done: int
    total: int
    wall_s: float
    interrupted: bool
    summary: dict[str, Any] | None


def execute(
    out_dir: str | Path,
    scheduler: str = "local",
    workers: int = 1,
    progress: Progress | None = None,
    *,
    limit: int | None = None,
    write_report: bool = True,
) -> SessionResult:
    """Run the plan entries the table lacks, stream each row to runs.csv as it finishes,
    then :func:`finalize` if the table is complete.

    Parameters
    ----------
    out_dir
        A directory made by :func:`create`.
    scheduler
        ``local``, ``dask`` or a Dask scheduler address.
    workers
        Local processes or LocalCluster workers.
    progress
        Called with (finished runs, total runs) after every row.
    limit
        Run at most this many of the remaining entries (the rest stay for a resume).
    write_report
        Write report.md and the figures on completion (summary.json is always written).

    Ctrl-C (KeyboardInterrupt) keeps every finished row, records the session and re-raises.
    """
    check_scheduler(scheduler, workers)
    camp = Campaign.open(out_dir)
    todo = camp.remaining()
    if limit is not None:
        todo = todo[: max(0, int(limit))]
    total = camp.definition.runs
    done = total - len(camp.remaining())
    setup = camp.setup()
    writer = store.RunsWriter(camp.out_dir, camp.cols)
    started = _now()
    t0 = time.perf_counter()
    ran = 0
    interrupted = False
    try:
        for row in run_tasks(fly_task, setup, todo, scheduler, workers):
            writer.write(row)
            ran += 1
            if progress is not None:
                progress(done + ran, total)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        writer.close()
        wall = time.perf_counter() - t0
        data = store.read_definition(camp.out_dir)
        data.setdefault("sessions", []).append({
            "started": started, "ended": _now(), "wall_s": wall, "runs": ran,
            "scheduler": describe(scheduler), "workers": workers, "interrupted": interrupted,
        })  # fmt: skip
        store.write_definition(camp.out_dir, data)
    # A resume of a finished campaign has nothing new to draw: its report stands.
    redraw = ran > 0 or not (camp.out_dir / "report.md").exists()
    summary = finalize(
        camp.out_dir, scheduler, workers, write_report=write_report and redraw and not interrupted
    )
    result = SessionResult(ran, done + ran, total, wall, interrupted, summary)
    if interrupted:
        raise KeyboardInterrupt
    return result


def finalize(
    out_dir: str | Path, scheduler: str = "local", workers: int = 1, *, write_report: bool = True
) -> dict[str, Any]:
    """summary.json (always), and once the table is complete: runs.csv sorted, runs.parquet,
    report.md and the figures. Returns the summary."""
    camp = Campaign.open(out_dir)
    rows = camp.rows()
    complete = {r["run_id"] for r in rows} == {e[0] for e in camp.plan}
    sessions = camp.data.get("sessions", [])
    s = report.summarize(rows)
    s.update({
        "complete": complete,
        "planned": camp.definition.runs,
        "wall_s": float(sum(x["wall_s"] for x in sessions)),
        "scheduler": describe(scheduler),
        "workers": workers,
        "design": camp.definition.label,
        "sampler": camp.definition.sampler,
        "seed": camp.definition.seed,
        "mission": camp.definition.mission.kind,
        "state_source": camp.definition.state_source,
        "sessions": len(sessions),
    })  # fmt: skip
    if complete:
        store.write_sorted(camp.out_dir, camp.cols, rows)
        if write_report:
            box = camp.definition.box.to_list()
            analysis = report.analyse(rows, box)
            s["influence"] = analysis["influence"]
            files = report.figures(
                rows, box, analysis["bins"], analysis["ranked"][:2], camp.out_dir
            )
            text = report.render_report(camp.data, s, analysis, report.worst_runs(rows), files,
                                        camp.out_dir)  # fmt: skip
            atomic_write_text(camp.out_dir / "report.md", text)
    atomic_write_text(camp.out_dir / "summary.json", json.dumps(s, indent=1) + "\n")
    return s


def replay(out_dir: str | Path, run_id: int) -> tuple[Path, dict[str, Any], bool | None]:
    """Fly run ``run_id`` again; write replay/run_<id>/trajectory.csv, outcome.json and
    figures. Returns (directory, the row, whether it equals the table's row, None if the
    table has no such row yet)."""
    camp = Campaign.open(out_dir)
    entries = {e[0]: e for e in camp.plan}
    if run_id not in entries:
        raise CampaignError(f"run {run_id} is not in the plan (0 .. {camp.definition.runs - 1})")
    _, seed, params = entries[run_id]
    row, traj = fly_traced(camp.setup(), run_id, seed, params)
    stored = {r["run_id"]: r for r in camp.rows()}.get(run_id)
    same = None if stored is None else _rows_equal(stored, row)
    dest = camp.out_dir / "replay" / f"run_{run_id}"
    dest.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        dest / "outcome.json",
        json.dumps({k: (None if store.is_nan(v) else v) for k, v in row.items()}, indent=1) + "\n",
    )
    if traj is not None:  # None: the plant broke down, the row says so
        _write_trajectory(dest, traj)
        _replay_figures(dest, traj, run_id, row)
    return dest, row, same


def _rows_equal(a: dict[str, Any], b: dict[str, Any]) -> bool:
    for k in a:
        va, vb = a[k], b.get(k)
        if isinstance(va, float) and isinstance(vb, float) and np.isnan(va) and np.isnan(vb):
            continue
        if va != vb:
            return False
    return True


def _write_trajectory(dest: Path, traj: Any) -> None:
    from quadpayload.sim.plant.state import STATE_NAMES

    header = ["t_s", *STATE_NAMES, *(f"{n}_d" for n in ("xP", "yP", "zP")),
              *(f"omega{i + 1}_rad_s" for i in range(4))]  # fmt: skip
    data = np.column_stack([traj.t_s, traj.x, traj.desired_position_m, traj.omega_applied])
    lines = [",".join(header)] + [",".join(repr(float(v)) for v in r) for r in data]
    atomic_write_text(dest / "trajectory.csv", "\n".join(lines) + "\n")


def _replay_figures(dest: Path, traj: Any, run_id: int, row: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadpayload.sim.plant import state as st

    t = traj.t_s
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i, name in enumerate(("x", "y", "z")):
        axes[0].plot(t, traj.position_m[:, i], label=f"{name}P")
        axes[0].plot(t, traj.desired_position_m[:, i], "k:", lw=0.8)
    axes[0].set_ylabel("payload [m]")
    axes[0].legend(loc="best")
    axes[1].plot(t, np.degrees(traj.x[:, st.ALPHA] - np.pi / 2), label="alpha - pi/2")
    axes[1].plot(t, np.degrees(traj.x[:, st.BETA]), label="beta")
    axes[1].set_ylabel("swing [deg]")
    axes[1].legend(loc="best")
    axes[2].plot(t, np.degrees(traj.x[:, st.PHI]), label="phi")
    axes[2].plot(t, np.degrees(traj.x[:, st.THETA]), label="theta")
    axes[2].set_ylabel("tilt [deg]")
    axes[2].legend(loc="best")
    axes[3].plot(t, traj.omega_applied)
    axes[3].set_ylabel("rotors [rad/s]")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    verdict = "success" if row["success"] else f"failure: {row['failure']}"
    fig.suptitle(f"Run {run_id} ({verdict})")
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.06, top=0.94, hspace=0.25)
    fig.savefig(dest / "trajectory.png", dpi=90)
    plt.close(fig)


def compare(dir_a: str | Path, dir_b: str | Path) -> tuple[dict[str, Any], str]:
    """Two campaigns on the same plan side by side: (comparison, Markdown)."""
    a, b = Campaign.open(dir_a), Campaign.open(dir_b)
    if a.plan != b.plan or a.definition.box != b.definition.box:
        raise CampaignError(
            f"{dir_a} and {dir_b} do not share their samples (same --runs, --seed, --sampler and "
            "--vary are needed)"
        )
    rows_a, rows_b = a.rows(), b.rows()
    cmp = report.compare(rows_a, rows_b, a.definition.box.to_list())
    la, lb = (
        f"{Path(d).name} ({c.data['design'].get('design', c.definition.label)})"
        for d, c in ((dir_a, a), (dir_b, b))
    )
    return cmp, report.render_compare(cmp, la, lb)
