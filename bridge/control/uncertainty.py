"""The uncertainty sections of a design configuration: ``[model]``, ``[robust]``, ``[certify]``.

- :class:`Augmentation` (``[model]``): rotor lag, loop delay and control rate the design
  model carries (:mod:`quadpayload.bridge.control.augment`);
- :class:`RobustBox` and its :class:`Vertex` plants (``[robust]``): the box of payload mass,
  cable length and rotor lag of a polytopic design (:mod:`quadpayload.bridge.control.robust`);
- :class:`Requirements` (``[certify]``): what the margin certificates must show.

Frozen and validated on construction, like the rest of
:class:`quadpayload.bridge.control.design.DesignConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from quadpayload.bridge.control.errors import DesignConfigError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant.state import TRACKING_STATE_NAMES

__all__ = ["Augmentation", "Requirements", "RobustBox", "Vertex"]


@dataclass(frozen=True)
class Augmentation:
    """Actuator dynamics of the design model (``[model]``; see :mod:`.augment`).

    Attributes
    ----------
    rotor_lag_s
        First-order rotor time constant tau, s (0: ideal rotors, no rotor states).
    delay_s
        Loop delay from sensing to the rotor command, s (without the zero-order hold).
    control_rate_hz
        Rate the law runs at, Hz (None: continuous). Its zero-order hold delays the command
        by half a period on average, which the model adds to ``delay_s``.
    """

    rotor_lag_s: float = 0.0
    delay_s: float = 0.0
    control_rate_hz: float | None = None

    def __post_init__(self) -> None:
        for name in ("rotor_lag_s", "delay_s"):
            v = getattr(self, name)
            if not (
                isinstance(v, int | float)
                and not isinstance(v, bool)
                and math.isfinite(v)
                and 0 <= v < 1.0
            ):
                raise DesignConfigError(f"[model] {name} must be a number in [0, 1) s, got {v!r}")
        r = self.control_rate_hz
        if r is not None:
            check_positive("[model] control_rate_hz", r, DesignConfigError)

    @property
    def hold_delay_s(self) -> float:
        """Half a control period (0 for a continuous law), s."""
        return 0.0 if self.control_rate_hz is None else 0.5 / self.control_rate_hz

    @property
    def model_delay_s(self) -> float:
        """Delay the model carries: loop delay plus the hold's half period, s."""
        return self.delay_s + self.hold_delay_s

    @property
    def has_rotors(self) -> bool:
        return self.rotor_lag_s > 0

    @property
    def has_delay(self) -> bool:
        return self.model_delay_s > 0

    @property
    def is_nominal(self) -> bool:
        """Neither rotor lag nor delay: the paper's 19-state model."""
        return not (self.has_rotors or self.has_delay)

    def state_names(self) -> tuple[str, ...]:
        """Order of the augmented state (and of the columns of K)."""
        names = TRACKING_STATE_NAMES
        if self.has_rotors:
            names = names + ("ew1", "ew2", "ew3", "ew4")
        if self.has_delay:
            names = names + ("xi1", "xi2", "xi3", "xi4")
        return names

    def to_dict(self) -> dict[str, Any]:
        return {
            "rotor_lag_s": self.rotor_lag_s,
            "delay_s": self.delay_s,
            "control_rate_hz": self.control_rate_hz,
            "model_delay_s": self.model_delay_s,
            "state_order": list(self.state_names()),
        }


def _range(name: str, value: Any) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise DesignConfigError(f"[robust] {name} must be two numbers [low, high]") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise DesignConfigError(
            f"[robust] {name} must satisfy 0 < low <= high, got [{lo:g}, {hi:g}]"
        )
    return lo, hi


@dataclass(frozen=True)
class Vertex:
    """One plant of the box: payload mass and cable length as multiples of the airframe's,
    and the rotor time constant, s."""

    payload_mass_scale: float
    cable_length_scale: float
    rotor_lag_s: float

    def airframe(self, base: Any) -> Any:
        """The airframe with this payload mass and cable length."""
        import dataclasses

        return dataclasses.replace(
            base,
            payload_mass_kg=base.payload_mass_kg * self.payload_mass_scale,
            cable_length_m=base.cable_length_m * self.cable_length_scale,
        )

    def to_dict(self) -> dict[str, float]:
        return {
            "payload_mass_scale": self.payload_mass_scale,
            "cable_length_scale": self.cable_length_scale,
            "rotor_lag_s": self.rotor_lag_s,
        }


@dataclass(frozen=True)
class RobustBox:
    """Ranges of the uncertain parameters (``[robust]``; see :mod:`.robust`).

    Attributes
    ----------
    payload_mass_scale
        Payload mass as a multiple of the airframe's, [low, high].
    cable_length_scale
        Cable length as a multiple of the airframe's, [low, high].
    rotor_lag_s
        Rotor time constant, s, [low, high].
    """

    payload_mass_scale: tuple[float, float] = (0.5, 1.5)
    cable_length_scale: tuple[float, float] = (0.7, 1.3)
    rotor_lag_s: tuple[float, float] = (0.010, 0.060)

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _range(f.name, getattr(self, f.name)))

    def vertices(self) -> tuple[Vertex, ...]:
        """The corners (a range with low == high contributes one value)."""
        return tuple(
            Vertex(m, c, t)
            for m in sorted(set(self.payload_mass_scale))
            for c in sorted(set(self.cable_length_scale))
            for t in sorted(set(self.rotor_lag_s))
        )

    def grid(self, n: int = 5) -> tuple[Vertex, ...]:
        """n points per range (n^3 plants); rotor lag spaced evenly in 1/tau, as the model."""

        def pts(r: tuple[float, float], inverse: bool = False) -> np.ndarray:
            if r[0] == r[1]:
                return np.array([r[0]])
            if inverse:
                return 1.0 / np.linspace(1.0 / r[0], 1.0 / r[1], n)
            return np.linspace(r[0], r[1], n)

        return tuple(
            Vertex(float(m), float(c), float(t))
            for m in pts(self.payload_mass_scale)
            for c in pts(self.cable_length_scale)
            for t in pts(self.rotor_lag_s, inverse=True)
        )

    def to_dict(self) -> dict[str, list[float]]:
        return {f.name: list(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class Requirements:
    """What the margin certificates must show (``[certify]``); a result that misses one is
    refused. 0: not required.

    Attributes
    ----------
    min_rotor_lag_s, min_delay_s
        Smallest tolerated rotor time constant and loop delay, s.
    min_disk_gain_db, min_disk_phase_deg
        Smallest loop-at-a-time disk margin at each rotor input.
    grid_points
        Points per range of the stability grid over the box.
    """

    min_rotor_lag_s: float = 0.0
    min_delay_s: float = 0.0
    min_disk_gain_db: float = 0.0
    min_disk_phase_deg: float = 0.0
    grid_points: int = 5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (
                isinstance(v, int | float)
                and not isinstance(v, bool)
                and math.isfinite(v)
                and v >= 0
            ):
                raise DesignConfigError(f"[certify] {f.name} must be a number >= 0, got {v!r}")
        if not (isinstance(self.grid_points, int) and self.grid_points >= 2):
            raise DesignConfigError("[certify] grid_points must be an integer >= 2")
