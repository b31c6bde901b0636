"""Missions: the step, the star, or a JSON file, relative to the payload's position at
engagement."""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.flight.config import FlightError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MissionSpec:
    """A mission, relative to the payload's position at engagement (paper frame, m, s).

    Attributes
    ----------
    kind
        ``step`` (the paper's step by ``offset_m``) or ``star`` (a pentagram through the start
        point, radius ``radius_m``, ``segment_s`` per edge).
    offset_m
        Step displacement (default the paper's (-1, 1, 1)).
    step_at_s
        Hover at the start this long before the step, s (so the engagement itself, which is
        bumpless, is not confused with the step, which is a jump by design).
    duration_s
        Mission length for a step, s (a star lasts as long as its reference).
    radius_m, segment_s, hold_s
        Star geometry and timing.
    """

    kind: str = "step"
    offset_m: tuple[float, float, float] = (-1.0, 1.0, 1.0)
    step_at_s: float = 0.5
    duration_s: float = 10.5
    radius_m: float = 1.0
    segment_s: float = 4.0
    hold_s: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ("step", "star"):
            raise FlightError(f"mission kind must be 'step' or 'star', got {self.kind!r}")
        offset = self.offset_m
        if (
            not isinstance(offset, tuple | list)
            or len(offset) != 3
            or not all(_is_number(v) and math.isfinite(v) for v in offset)
        ):
            raise FlightError(f"mission offset_m must be 3 finite numbers (m), got {offset!r}")
        object.__setattr__(self, "offset_m", tuple(float(v) for v in offset))
        for name, minimum in (("step_at_s", 0.0), ("duration_s", None), ("radius_m", None),
                              ("segment_s", None), ("hold_s", 0.0)):  # fmt: skip
            value = getattr(self, name)
            ok = _is_number(value) and math.isfinite(value)
            ok = ok and (value >= minimum if minimum is not None else value > 0)
            if not ok:
                bound = ">= 0" if minimum is not None else "positive"
                raise FlightError(f"mission {name} must be a finite number {bound}, got {value!r}")
            object.__setattr__(self, name, float(value))

    @classmethod
    def from_arg(cls, text: str) -> MissionSpec:
        """``step``, ``star`` or a JSON file ``{"kind": ..., ...}`` with the fields above."""
        if text in ("step", "star"):
            return cls(kind=text)
        path = Path(text)
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise FlightError(f"mission file {path}: {exc.strerror}") from None
        except json.JSONDecodeError as exc:
            raise FlightError(f"mission file {path}: not JSON ({exc})") from None
        except UnicodeDecodeError:
            raise FlightError(f"mission file {path}: not a UTF-8 text file") from None
        if not isinstance(data, dict):
            raise FlightError(f"mission file {path}: expected a JSON object")
        allowed = set(cls.__dataclass_fields__)
        unknown = set(data) - allowed
        if unknown:
            raise FlightError(f"mission file {path}: unknown key(s) {', '.join(sorted(unknown))}"
                              f"; allowed: {', '.join(sorted(allowed))}")  # fmt: skip
        try:
            return cls(**data)
        except FlightError as exc:
            raise FlightError(f"mission file {path}: {exc}") from None

    def build(
        self, plant: Any, start_m: np.ndarray, *, tabulated: bool = True
    ) -> tuple[Any, float]:
        """(reference, duration in s) starting at the payload position ``start_m``.

        The star is served from a table (:func:`star_table`, built once per plant and shape,
        then translated): sampling the star itself costs about 250 us, a sixteenth of a
        250 Hz control period, which a real-time loop on the estimator cannot spare.
        ``tabulated=False`` gives the star itself (no table to build, e.g. mid-flight).
        """
        from quadpayload.bridge.control.reference import StarReference, StepReference

        start = tuple(float(v) for v in start_m)
        if self.kind == "step":
            target = tuple(s + o for s, o in zip(start, self.offset_m, strict=True))
            ref = StepReference(plant, target_m=target, start_m=start, t_step_s=self.step_at_s,
                                duration_s=self.duration_s)  # fmt: skip
            return ref, self.duration_s
        probe = StarReference(plant, (0.0, 0.0, 0.0), self.radius_m, self.segment_s, self.hold_s)
        first = probe.vertices_m[0]
        center = np.array([s - f for s, f in zip(start, first, strict=True)])
        if tabulated:
            table = star_table(plant, self.radius_m, self.segment_s, self.hold_s)
            return translated(table, center), float(table.duration_s)
        ref = StarReference(plant, tuple(center), self.radius_m, self.segment_s, self.hold_s)
        return ref, float(ref.duration_s)


#: Tables of the star, per plant (by identity) and shape; a flight uses one or two.
_STAR_TABLES: list[tuple[Any, tuple[float, float, float], Any]] = []
#: The star's table rate, Hz: linear interpolation is then within 1e-5 m of the star.
STAR_TABLE_RATE_HZ = 250.0


def star_table(plant: Any, radius_m: float, segment_s: float, hold_s: float) -> Any:
    """The star centred on the origin, tabulated at :data:`STAR_TABLE_RATE_HZ` (cached)."""
    from quadpayload.bridge.control.reference import StarReference, TabulatedReference

    shape = (radius_m, segment_s, hold_s)
    for p, sh, table in _STAR_TABLES:
        if p is plant and sh == shape:
            return table
    star = StarReference(plant, (0.0, 0.0, 0.0), radius_m, segment_s, hold_s)
    table = TabulatedReference.of(star, STAR_TABLE_RATE_HZ)
    del _STAR_TABLES[:-3]  # a long-lived process does not keep every plant it has flown
    _STAR_TABLES.append((plant, shape, table))
    return table


def translated(table: Any, offset_m: np.ndarray) -> Any:
    """``table`` moved by ``offset_m`` (payload position; the dynamics do not depend on it)."""
    from quadpayload.bridge.control.reference import TabulatedReference
    from quadpayload.sim.plant.state import N_STATES, PAYLOAD_POSITION

    shift = np.zeros(N_STATES)
    shift[list(PAYLOAD_POSITION)] = offset_m
    x_d = table.x_d + shift
    x_d.setflags(write=False)
    return TabulatedReference(table.t_s, x_d, table.u_d, table.initial_state + shift)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
