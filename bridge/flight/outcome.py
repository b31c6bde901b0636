"""How a flight ends: its outcome, the stop the loop raises, and the hover sample it
engages from."""

from __future__ import annotations

from dataclasses import dataclass, field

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
