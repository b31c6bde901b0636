"""The controller's internals, one CSV row per control step, and a JSON-lines event log.

Columns of ``internals.csv`` (SI units, paper frame and order)::

    t_s, x_<state> (16), xd_<state> (16), ebar_<state> (19), w<i>_rad_s (4, model rotor
    order, the command after saturation), du<i>_rad_s (4, the feedback part K ebar),
    sat (bit i set when rotor i+1 was clipped), latency_s, gains

``latency_s`` is the time from the arrival of the telemetry that triggered the step to the
motor command leaving (NaN where the step was not triggered by telemetry). ``gains`` counts the
gain swaps so far (0 = the gains the flight started with), so a live re-synthesis shows in
every row after it. Rows are flushed at least every ``flush_interval_s`` (default 0.1 s).

``events.jsonl`` holds one JSON object per event (engage, mode changes, gain swaps, stale
inputs, the reason the flight ended): ``{"t_s": ..., "event": ..., ...}``.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.flight.csv_log import CsvLog, read_csv_log
from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import (
    N_INPUTS,
    N_STATES,
    N_TRACKING,
    STATE_NAMES,
    TRACKING_STATE_NAMES,
)

log = logging.getLogger(__name__)

COLUMNS: tuple[str, ...] = (
    "t_s",
    *(f"x_{n}" for n in STATE_NAMES),
    *(f"xd_{n}" for n in STATE_NAMES),
    *(f"ebar_{n}" for n in TRACKING_STATE_NAMES),
    *(f"w{i}_rad_s" for i in range(1, N_INPUTS + 1)),
    *(f"du{i}_rad_s" for i in range(1, N_INPUTS + 1)),
    "sat",
    "latency_s",
    "gains",
)

INTERNALS_FILE = "internals.csv"
EVENTS_FILE = "events.jsonl"


class InternalsLogError(QuadPayloadError, ValueError):
    """An internals log cannot be written or read (names the file and what is wrong)."""


class InternalsLog(CsvLog):
    """Writes ``internals.csv`` (one row per control step) in a log directory.

    Parameters
    ----------
    path
        The CSV file to create.
    flush_interval_s
        Rows reach the file at most this late.
    clock
        Monotonic clock for the flush interval (injectable).
    """

    def __init__(
        self,
        path: str | Path,
        flush_interval_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(path, COLUMNS, flush_interval_s, clock)

    def write(
        self,
        t_s: float,
        x: np.ndarray,
        x_d: np.ndarray,
        ebar: np.ndarray,
        omega_rad_s: np.ndarray,
        latency_s: float = math.nan,
        gains: int = 0,
        du_rad_s: np.ndarray | None = None,
        saturated: np.ndarray | None = None,
    ) -> None:
        """Append one control step (shapes 16, 16, 19, 4; du 4 and saturated 4 optional)."""
        du = np.full(N_INPUTS, math.nan) if du_rad_s is None else du_rad_s
        parts = (np.ravel(x), np.ravel(x_d), np.ravel(ebar), np.ravel(omega_rad_s), np.ravel(du))
        if tuple(p.size for p in parts) != (N_STATES, N_STATES, N_TRACKING, N_INPUTS, N_INPUTS):
            raise InternalsLogError(
                f"internals row needs x (16), x_d (16), ebar (19), omega (4), du (4); got "
                f"{tuple(p.size for p in parts)}"
            )
        sat = 0 if saturated is None else sum(1 << i for i, s in enumerate(saturated) if s)
        row = [repr(float(t_s))]
        for p in parts:
            row.extend(repr(float(v)) for v in p)
        row.append(str(sat))
        row.append(repr(float(latency_s)))
        row.append(str(int(gains)))
        self.write_row(row)


class EventLog:
    """Appends events as JSON lines; each line reaches the file at once (events are rare)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w")  # noqa: SIM115 - closed in close()

    def write(self, t_s: float, event: str, **fields: Any) -> None:
        record = {"t_s": float(t_s), "event": event, **fields}
        self._file.write(json.dumps(record, default=_jsonable) + "\n")
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def read_internals(path: str | Path) -> dict[str, np.ndarray]:
    """Read an ``internals.csv``: column name -> array (a row cut short by a crash is dropped).

    Returns also the stacked arrays ``t_s`` (n), ``x``, ``x_d`` (n x 16), ``ebar`` (n x 19),
    ``omega``, ``du`` (n x 4), ``saturated`` (n x 4, bool), ``latency_s`` (n), ``gains`` (n).

    Raises
    ------
    InternalsLogError
        If the file is missing, its header is not the expected one, or it has no rows.
    """
    data = read_csv_log(path, COLUMNS, InternalsLogError, "an internals log",
                        "no control steps logged")  # fmt: skip
    out = {name: data[:, i] for i, name in enumerate(COLUMNS)}
    out["x"] = data[:, 1:17]
    out["x_d"] = data[:, 17:33]
    out["ebar"] = data[:, 33:52]
    out["omega"] = data[:, 52:56]
    out["du"] = data[:, 56:60]
    sat = data[:, 60].astype(int)
    out["saturated"] = ((sat[:, None] >> np.arange(N_INPUTS)) & 1) == 1
    out["gains"] = data[:, -1].astype(int)
    return out


def read_events(path: str | Path) -> list[dict[str, Any]]:
    """Read an ``events.jsonl`` (a line cut short by a crash is dropped)."""
    events = []
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise InternalsLogError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InternalsLogError(f"{path}: not an event log (not UTF-8 text)") from None
    for line in lines:
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            log.warning("%s: unreadable event line dropped", path)
    return events
