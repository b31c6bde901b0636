"""How a flight ends: its outcome, the stop the loop raises, and the hover sample it
engages from."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class HoverSample:
    """A reference sample holding hover at one point (what the vehicle does when engaged)."""

    x_d: np.ndarray
    u_d: np.ndarray


# ------------------------------------------------------------------------------- outcome
@dataclass
class FlightOutcome:
    """How a flight ended.

    Attributes
    ----------
    reason
        ``mission complete``, ``off target`` (the mission's time ran out with the payload
        beyond the arrival tolerance), ``safety limit``, ``interrupted``, ``stale telemetry``,
        ``vehicle left OFFBOARD``, ``estimator`` (the state estimate left its bounds) or
        ``error``.
    message
        One line for the user.
    handed_back
        Whether the vehicle acknowledged the end mode (Hold / Land).
    steps
        Control steps flown.
    gain_swaps
        Live re-synthesis swaps.
    """

    reason: str
    message: str
    handed_back: bool
    steps: int
    gain_swaps: int = 0
    latency_s: list[float] = field(default_factory=list, repr=False)

    @property
    def ok(self) -> bool:
        return self.reason == "mission complete" and self.handed_back


class FlightStop(Exception):
    """Raised inside the loop to end the flight with a reason (an outcome's ``reason``)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message


def write_outcome(log_dir: str | Path | None, outcome: FlightOutcome, **extra: Any) -> None:
    """``outcome.json`` in the flight's log directory (nothing without one)."""
    if log_dir is None:
        return
    record = {"reason": outcome.reason, "message": outcome.message, **extra,
              "handed_back": outcome.handed_back, "steps": outcome.steps,
              "gain_swaps": outcome.gain_swaps}  # fmt: skip
    (Path(log_dir) / "outcome.json").write_text(json.dumps(record, indent=2) + "\n")


def exit_code(outcome: FlightOutcome) -> int:
    """``fly``'s exit status: 0 as planned, 130 interrupted, 1 otherwise."""
    if outcome.reason == "interrupted":
        return 130
    return 0 if outcome.ok else 1
