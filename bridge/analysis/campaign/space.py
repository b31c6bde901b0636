"""What a campaign varies: the parameters, their units and default ranges, and the box.

Each parameter perturbs one thing of a flight that differs on real airframes: the true
airframe (payload mass, cable length, inertia, rotor coefficients), the actuators (rotor time
constant), the loop (delay from state to command) or the start (initial swing, position
offset). Ranges are overridable per campaign (``--vary NAME=LO:HI``); a range is a closed
interval ``LO < HI`` within the parameter's physical bounds.

The controller is always designed on the nominal airframe; only the flown plant changes.
The sensors (noise and latency) act when the law reads the estimate (``--state-source
estimate``, the default); with ``truth`` they are sampled but have no effect. Parameters of
models a campaign cannot run are listed in :data:`PENDING` with what they need, so a campaign
asked for them refuses with one line instead of flying without them (none at present).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

from quadpayload.firmware_params import Airframe, QuadPayloadError


class CampaignError(QuadPayloadError, ValueError):
    """A campaign setting is wrong (unknown parameter, bad range, bad directory...)."""


@dataclass(frozen=True)
class Parameter:
    """One varied quantity.

    Attributes
    ----------
    name
        Name in tables and on the command line (unit suffix included).
    low, high
        Default range; relative to the nominal airframe's ``relative_to`` attribute when that
        is set (e.g. 0.5 .. 1.5 times the nominal payload mass).
    minimum, maximum
        Physical bounds any range must lie within.
    description
        What it perturbs, for tables and ``--list-parameters``.
    relative_to
        Attribute of :class:`firmware_params.Airframe` the default range scales, or None.
    """

    name: str
    low: float
    high: float
    minimum: float
    maximum: float
    description: str
    relative_to: str | None = None

    def default_range(self, airframe: Airframe) -> tuple[float, float]:
        """The default (low, high) for this nominal airframe."""
        if self.relative_to is None:
            return (self.low, self.high)
        nominal = float(getattr(airframe, self.relative_to))
        return (self.low * nominal, self.high * nominal)


#: The parameters a campaign can vary, in table order.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("payload_mass_kg", 0.5, 1.5, 1e-6, math.inf,
              "true payload mass, kg (default 0.5x-1.5x nominal)", "payload_mass_kg"),
    Parameter("cable_length_m", 0.7, 1.3, 1e-3, math.inf,
              "true cable length, m (default 0.7x-1.3x nominal)", "cable_length_m"),
    Parameter("inertia_error", -0.2, 0.2, -0.9, 10.0,
              "relative error of the quad's inertia (Ixx, Iyy, Izz scaled by 1 + e)"),
    Parameter("thrust_coef_error", -0.1, 0.1, -0.9, 10.0,
              "relative error of every rotor's thrust coefficient CA_ROTOR{n}_CT"),
    Parameter("moment_coef_error", -0.2, 0.2, -0.9, 10.0,
              "relative error of every rotor's moment ratio CA_ROTOR{n}_KM"),
    Parameter("motor_tau_s", 0.01, 0.06, 0.0, 1.0,
              "first-order rotor-speed time constant, s"),
    Parameter("loop_delay_s", 0.0, 0.02, 0.0, 1.0,
              "delay from the state the law reads to its command at the rotors, s"),
    Parameter("initial_swing_rad", 0.0, 0.2, 0.0, 1.2,
              "initial cable swing from the vertical, rad (direction drawn from the run seed)"),
    Parameter("position_offset_m", 0.0, 0.3, 0.0, 10.0,
              "initial payload offset from the mission start, m (direction from the run seed)"),
    # Calm by default (held at 0), so the default box stays the one docs/campaign.md reports
    # on; --vary wind_mean_m_s=0:5 --vary gust_intensity_m_s=0:7.7 is the harsh preset's air.
    Parameter("wind_mean_m_s", 0.0, 0.0, 0.0, 50.0,
              "mean wind speed, m/s, horizontal (direction from the run seed)"),
    Parameter("gust_intensity_m_s", 0.0, 0.0, 0.0, 50.0,
              "MIL-F-8785C turbulence: wind speed at 20 ft (SIM_WIND_W20), m/s"),
    Parameter("payload_drag_m2", 0.005, 0.005, 0.0, 10.0,
              "payload drag area C_d A (SIM_DRAG_PAY; harsh preset 0.005), m^2"),
    # The vehicle's nominal sensors (the SIM_* defaults) with their noise scaled and their
    # latency set: from half to twice nominal noise, from the encoder's to 3x the estimate's
    # nominal latency.
    Parameter("sensor_noise_scale", 0.5, 2.0, 0.0, 100.0,
              "every sensor white noise and bias random walk times this (nominal SIM_* = 1)"),
    Parameter("sensor_latency_s", 0.005, 0.03, 0.0, 0.5,
              "latency of the estimate and the cable encoder (SIM_EST_LAT, SIM_CBL_LAT), s"),
)  # fmt: skip

#: Parameters whose models the closed loop does not run -> what they need (none at present).
PENDING: dict[str, str] = {}

BY_NAME: dict[str, Parameter] = {p.name: p for p in PARAMETERS}


@dataclass(frozen=True)
class Box:
    """The sampled ranges, in :data:`PARAMETERS` order: ((name, low, high), ...)."""

    ranges: tuple[tuple[str, float, float], ...]

    def __post_init__(self) -> None:
        seen = set()
        for name, lo, hi in self.ranges:
            if name not in BY_NAME:
                raise CampaignError(unknown_parameter_message(name))
            if name in seen:
                raise CampaignError(f"parameter {name} appears twice in the box")
            seen.add(name)
            check_range(BY_NAME[name], lo, hi, allow_point=True)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(r[0] for r in self.ranges)

    def scale(self, unit: list[float]) -> dict[str, float]:
        """Parameter values of a point of the unit cube (one coordinate per range)."""
        return {
            name: lo + u * (hi - lo) for (name, lo, hi), u in zip(self.ranges, unit, strict=True)
        }

    def to_list(self) -> list[list]:
        return [[n, lo, hi] for n, lo, hi in self.ranges]

    @classmethod
    def from_list(cls, data: list) -> Box:
        try:
            return cls(tuple((str(n), float(lo), float(hi)) for n, lo, hi in data))
        except (TypeError, ValueError) as exc:
            if isinstance(exc, CampaignError):
                raise
            raise CampaignError(f"malformed parameter box {data!r}") from None


def unknown_parameter_message(name: str) -> str:
    if name in PENDING:
        return f"parameter {name} needs {PENDING[name]}, which campaigns do not run yet"
    close = difflib.get_close_matches(name, list(BY_NAME), n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"unknown parameter {name!r}{hint}; known: {', '.join(BY_NAME)}"


def check_range(p: Parameter, lo: float, hi: float, *, allow_point: bool = False) -> None:
    """Raise :class:`CampaignError` unless ``p.minimum <= lo < hi <= p.maximum`` (finite;
    ``lo == hi`` too with ``allow_point``: a parameter held fixed)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise CampaignError(f"{p.name}: range {lo:g}:{hi:g} must be finite")
    if lo > hi or (lo == hi and not allow_point):
        kind = "empty" if lo == hi else "inverted"
        raise CampaignError(f"{p.name}: range {lo:g}:{hi:g} is {kind}; give LO < HI")
    if lo < p.minimum or hi > p.maximum:
        raise CampaignError(
            f"{p.name}: range {lo:g}:{hi:g} leaves the physical bounds {p.minimum:g}:{p.maximum:g}"
        )


def parse_vary(text: str) -> tuple[str, float, float]:
    """``NAME=LO:HI`` -> (name, lo, hi), checked against the parameter's bounds; ``NAME=V``
    holds the parameter at V (lo = hi = V)."""
    name, sep, rng = text.partition("=")
    name = name.strip()
    if not sep:
        raise CampaignError(f"--vary {text!r}: expected NAME=LO:HI")
    if name not in BY_NAME:
        raise CampaignError(unknown_parameter_message(name))
    lo_txt, sep, hi_txt = rng.partition(":")
    try:
        lo = float(lo_txt)
        hi = float(hi_txt) if sep else lo
    except ValueError:
        raise CampaignError(f"--vary {text!r}: LO and HI must be numbers") from None
    check_range(BY_NAME[name], lo, hi, allow_point=not sep)
    return name, lo, hi


def build_box(airframe: Airframe, vary: list[str] | tuple[str, ...] = ()) -> Box:
    """The default box of ``airframe`` with the ``--vary`` overrides applied."""
    overrides: dict[str, tuple[float, float]] = {}
    for text in vary:
        name, lo, hi = parse_vary(text)
        if name in overrides:
            raise CampaignError(f"--vary {name} given twice")
        overrides[name] = (lo, hi)
    ranges = []
    for p in PARAMETERS:
        lo, hi = overrides.get(p.name, p.default_range(airframe))
        ranges.append((p.name, float(lo), float(hi)))
    return Box(tuple(ranges))
