"""A campaign directory on disk: its definition, the plan, and the streamed results table.

::

    DIR/campaign.json   what the campaign is (design, box, sampler, seed, mission, criteria,
                        nominal airframe) and one entry per session that ran it
    DIR/gains.json      the gain every run flies (a :class:`DesignResult` file)
    DIR/plan.csv        run_id, seed and the sampled parameters of every run
    DIR/runs.csv        one row per finished run, appended as runs finish (completion order
                        while running; sorted by run_id once the campaign is complete)
    DIR/runs.parquet    the same table, where pyarrow is installed

A row is written and flushed as soon as its run finishes, so an interrupted campaign keeps
every finished run; a line cut short by a hard kill is dropped when the table is read back.
Floats are written with ``repr`` (shortest round-trip), so a table read back is bitwise the
table computed.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import math
from pathlib import Path
from typing import Any, TextIO

from quadpayload.bridge.analysis.campaign.run import OUTCOMES
from quadpayload.bridge.analysis.campaign.space import CampaignError
from quadpayload.firmware_params import Airframe, atomic_write_text
from quadpayload.firmware_params.airframe import Rotor

log = logging.getLogger(__name__)

FORMAT = "quadpayload-campaign/1"
DEFINITION = "campaign.json"
GAINS = "gains.json"
PLAN = "plan.csv"
RUNS = "runs.csv"
PARQUET = "runs.parquet"


def columns(param_names: tuple[str, ...] | list[str]) -> list[str]:
    """The table's columns: run_id, seed, the parameters, success, failure, the outcomes."""
    return ["run_id", "seed", *param_names, "success", "failure", *OUTCOMES]


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "True" if value else "False"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse(column: str, text: str) -> Any:
    if column in ("run_id", "seed"):
        return int(text)
    if column == "success":
        if text not in ("True", "False"):
            raise ValueError(f"success must be True or False, got {text!r}")
        return text == "True"
    if column == "failure":
        return text
    if column == "slack_events" and text.lstrip("-").isdigit():
        return int(text)
    return float(text)


def airframe_to_dict(airframe: Airframe) -> dict[str, Any]:
    return dataclasses.asdict(airframe)


def airframe_from_dict(data: dict[str, Any]) -> Airframe:
    try:
        rotors = tuple(
            Rotor(
                tuple(float(v) for v in r["position_frd_m"]),
                float(r["moment_ratio_m"]),
                float(r["thrust_coef_n"]),
            )  # fmt: skip
            for r in data["rotors"]
        )
        return Airframe(
            quad_mass_kg=float(data["quad_mass_kg"]),
            payload_mass_kg=float(data["payload_mass_kg"]),
            cable_length_m=float(data["cable_length_m"]),
            gravity_m_s2=float(data["gravity_m_s2"]),
            inertia_kg_m2=tuple(float(v) for v in data["inertia_kg_m2"]),
            omega_max_rad_s=float(data["omega_max_rad_s"]),
            rotors=rotors,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise CampaignError(f"{DEFINITION}: malformed airframe ({exc})") from None


def read_definition(out_dir: Path) -> dict[str, Any]:
    path = out_dir / DEFINITION
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CampaignError(f"{out_dir} holds no campaign ({DEFINITION} missing)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CampaignError(f"{path}: cannot read: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CampaignError(f"{path}: not a campaign definition of format {FORMAT}")
    return data


def write_definition(out_dir: Path, data: dict[str, Any]) -> None:
    atomic_write_text(out_dir / DEFINITION, json.dumps(data, indent=1) + "\n")


def write_plan(out_dir: Path, names: tuple[str, ...], plan: list) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run_id", "seed", *names])
    for run_id, seed, params in plan:
        w.writerow([run_id, seed, *(repr(float(params[n])) for n in names)])
    atomic_write_text(out_dir / PLAN, buf.getvalue())


def read_plan(out_dir: Path, names: tuple[str, ...]) -> list[tuple[int, int, dict[str, float]]]:
    path = out_dir / PLAN
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CampaignError(f"{path}: cannot read: {exc.strerror}") from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or rows[0] != ["run_id", "seed", *names]:
        raise CampaignError(f"{path}: header does not match the campaign's parameters")
    try:
        return [
            (int(r[0]), int(r[1]), {n: float(v) for n, v in zip(names, r[2:], strict=True)})
            for r in rows[1:]
        ]
    except (ValueError, IndexError) as exc:
        raise CampaignError(f"{path}: malformed row ({exc})") from None


def read_runs(out_dir: Path, cols: list[str]) -> list[dict[str, Any]]:
    """The finished rows (first row per run_id); a cut or malformed line is dropped."""
    path = out_dir / RUNS
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise CampaignError(f"{path}: cannot read: {exc.strerror}") from None
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # the last line was cut by a hard stop
    lines = list(csv.reader(io.StringIO(text)))
    if not lines:
        return []
    if lines[0] != cols:
        raise CampaignError(f"{path}: header does not match the campaign's columns")
    out: dict[int, dict[str, Any]] = {}
    for n, fields in enumerate(lines[1:], start=2):
        try:
            row = {c: _parse(c, v) for c, v in zip(cols, fields, strict=True)}
        except ValueError as exc:
            log.warning("%s: line %d dropped (%s)", path, n, exc)
            continue
        out.setdefault(row["run_id"], row)
    return list(out.values())


class RunsWriter:
    """Appends rows to runs.csv, one flushed line per finished run."""

    def __init__(self, out_dir: Path, cols: list[str]) -> None:
        self.path = out_dir / RUNS
        self.cols = cols
        if self.path.exists():
            # Drop a line a hard stop cut short, so appended rows start on a line of their own.
            text = self.path.read_text(encoding="utf-8")
            if text and not text.endswith("\n"):
                atomic_write_text(self.path, text[: text.rfind("\n") + 1])
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f: TextIO = open(self.path, "a", encoding="utf-8", newline="")  # noqa: SIM115
        self._w = csv.writer(self._f, lineterminator="\n")
        if new:
            self._w.writerow(cols)
            self._f.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow([_fmt(row[c]) for c in self.cols])
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def write_sorted(out_dir: Path, cols: list[str], rows: list[dict[str, Any]]) -> None:
    """runs.csv sorted by run_id (atomically), and runs.parquet where pyarrow is installed."""
    rows = sorted(rows, key=lambda r: r["run_id"])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_fmt(r[c]) for c in cols])
    atomic_write_text(out_dir / RUNS, buf.getvalue())
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return
    data = {}
    for c in cols:
        values = [r[c] for r in rows]
        if c == "slack_events":
            values = [float(v) for v in values]
        data[c] = values
    pq.write_table(pa.table(data), out_dir / PARQUET)


def is_nan(v: Any) -> bool:
    return isinstance(v, float) and math.isnan(v)
