"""Design configuration of the LMI controllers: weights, constraints, scaling, solver margins.

The configuration is a tree of frozen dataclasses, validated on construction, read from a
TOML file with :func:`load_design_config`. Every field has a documented default; the
defaults (:data:`DEFAULT_CONFIG`, shipped as ``bridge/control/designs/default.toml``) are the ones
chosen so that the three designs show the paper's Section 4 behaviour on the paper's
airframe (see ``docs/synthesis.md`` for the reasoning).

Weights are given per *group* of the 19 extended error states (paper order plus the three
position-error integrals) and for the rotor-speed correction ``du``:

=============  =================================  ===========
group          states                             unit
=============  =================================  ===========
position       xP, yP, zP errors                  m
velocity       xP', yP', zP' errors               m/s
swing          alpha, beta                        rad
swing_rate     alpha', beta'                      rad/s
tilt           phi, theta                         rad
tilt_rate      phi', theta'                       rad/s
yaw            psi                                rad
yaw_rate       psi'                               rad/s
integral       integrals of the position errors   m s
input          du_1 .. du_4                       rad/s
=============  =================================  ===========

A performance output is ``z = [diag(w_state) ebar; diag(w_input) du]`` (rows with zero
weight are dropped), so a weight is the inverse of the error one is willing to accept in
that state, in the state's unit.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.control.errors import DesignConfigError
from quadpayload.bridge.control.uncertainty import Augmentation, Requirements, RobustBox
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant.state import (
    ANGLE_RATES,
    ANGLES,
    CABLE_ANGLES,
    CABLE_RATES,
    DPSI,
    INTEGRALS,
    N_INPUTS,
    N_TRACKING,
    PAYLOAD_POSITION,
    PAYLOAD_VELOCITY,
    PSI,
    TILT,
    TILT_RATES,
    TRACKING_STATE_NAMES,
)

#: Weight group -> indices into the tracking state (state.TRACKING_STATE_NAMES).
STATE_GROUPS: dict[str, np.ndarray] = {
    "position": PAYLOAD_POSITION,
    "velocity": PAYLOAD_VELOCITY,
    "swing": CABLE_ANGLES,
    "swing_rate": CABLE_RATES,
    "tilt": TILT,
    "tilt_rate": TILT_RATES,
    "yaw": np.array([PSI]),
    "yaw_rate": np.array([DPSI]),
    "integral": INTEGRALS,
}

#: Path of the shipped default design file.
DEFAULT_DESIGN_PATH = Path(__file__).with_name("designs") / "default.toml"


@dataclass(frozen=True)
class Weights:
    """Diagonal weights of one performance output (see the module docstring for units)."""

    position: float = 0.0
    velocity: float = 0.0
    swing: float = 0.0
    swing_rate: float = 0.0
    tilt: float = 0.0
    tilt_rate: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0
    integral: float = 0.0
    input: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_positive(f.name, getattr(self, f.name), DesignConfigError, allow_zero=True)

    def state_vector(self) -> np.ndarray:
        """Weight of each of the 19 extended states."""
        w = np.zeros(N_TRACKING)
        for group, idx in STATE_GROUPS.items():
            w[idx] = getattr(self, group)
        return w

    def input_vector(self) -> np.ndarray:
        """Weight of each of the 4 rotor-speed corrections, per rad/s."""
        return np.full(N_INPUTS, self.input)


@dataclass(frozen=True)
class Constraints:
    """Input and output constraints of Lemmas 2 and 3 over the invariant ellipsoid.

    Attributes
    ----------
    input_max_rad_s
        Bound on each rotor-speed correction |du_i|, rad/s (hover is 700 of 1000 rad/s on
        the paper's airframe, so 280 keeps 0 < omega < 1000 with a margin).
    outputs
        Output constraints |zc_j| <= max: extended-state name -> bound in that state's unit.
    alpha
        Level of the ellipsoid {e : e' X^-1 e <= alpha}.
    initial_error
        Extended initial error e0 (19 numbers; the integrals are normally 0) that the
        ellipsoid must contain, via [[alpha, e0'], [e0, X]] >= 0, so the bounds hold for
        the manoeuvre that starts there. Default: the paper's step, payload from (0, 0, 0)
        to (-1, 1, 1) m. An empty list drops this LMI (the bounds then hold only for the
        initial errors inside the ellipsoid the solver happens to choose).
    apply_to
        Designs that carry the constraints ("hinf", "mixed"; "h2" also accepted).
    """

    input_max_rad_s: float = 280.0
    outputs: dict[str, float] = field(default_factory=lambda: {"phi": 0.5, "theta": 0.5})
    alpha: float = 1000.0
    initial_error: tuple[float, ...] = (
        -1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip
    apply_to: tuple[str, ...] = ("hinf", "mixed")

    def __post_init__(self) -> None:
        check_positive("constraints.input_max_rad_s", self.input_max_rad_s, DesignConfigError)
        check_positive("constraints.alpha", self.alpha, DesignConfigError)
        if not isinstance(self.outputs, dict):
            raise DesignConfigError(
                "constraints.outputs must be a table of state name -> bound, got "
                f"{type(self.outputs).__name__}"
            )
        if not isinstance(self.initial_error, list | tuple) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in self.initial_error
        ):
            raise DesignConfigError(
                "constraints.initial_error must be a list of 19 numbers (or empty), got "
                f"{self.initial_error!r}"
            )
        if not isinstance(self.apply_to, list | tuple) or not all(
            isinstance(d, str) for d in self.apply_to
        ):
            raise DesignConfigError(
                f"constraints.apply_to must be a list of design names, got {self.apply_to!r}"
            )
        object.__setattr__(self, "outputs", dict(self.outputs))
        for name, bound in self.outputs.items():
            if name not in TRACKING_STATE_NAMES:
                raise DesignConfigError(
                    f"constraints.outputs: unknown state {name!r}; use one of "
                    f"{', '.join(TRACKING_STATE_NAMES)}"
                )
            check_positive(f"constraints.outputs.{name}", bound, DesignConfigError)
        e0 = tuple(float(v) for v in self.initial_error)
        if len(e0) not in (0, len(TRACKING_STATE_NAMES)) or not all(map(math.isfinite, e0)):
            raise DesignConfigError(
                f"constraints.initial_error must be 19 finite numbers (or empty), got {len(e0)}"
            )
        object.__setattr__(self, "initial_error", e0)
        apply_to = tuple(self.apply_to)
        for d in apply_to:
            if d not in ("h2", "hinf", "mixed"):
                raise DesignConfigError(
                    f"constraints.apply_to: {d!r} is not one of h2, hinf, mixed"
                )
        object.__setattr__(self, "apply_to", apply_to)


@dataclass(frozen=True)
class Scaling:
    """Typical magnitudes used to scale states and inputs to O(1) inside the solver.

    The LMIs are solved for ebar_s = S_x^-1 ebar and du_s = du / input_rad_s; the gain is
    scaled back, so the result does not depend on these numbers, only the conditioning.
    """

    position_m: float = 1.0
    velocity_m_s: float = 1.0
    angle_rad: float = 0.1
    rate_rad_s: float = 1.0
    integral_m_s: float = 1.0
    input_rad_s: float = 100.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_positive(f"scaling.{f.name}", getattr(self, f.name), DesignConfigError)

    def state_vector(self) -> np.ndarray:
        """Scale of each of the 19 extended states."""
        s = np.empty(N_TRACKING)
        s[PAYLOAD_POSITION] = self.position_m
        s[PAYLOAD_VELOCITY] = self.velocity_m_s
        s[ANGLES] = self.angle_rad
        s[ANGLE_RATES] = self.rate_rad_s
        s[INTEGRALS] = self.integral_m_s
        return s


@dataclass(frozen=True)
class DecayRates:
    """Minimum closed-loop decay rate per design, 1/s (an LMI region: Re(poles) < -d).

    The paper has none; without it the minimum-gamma H-infinity gain leaves the cable
    pendulum (4.6 rad/s) almost undamped, because the H-infinity norm sees only the worst
    direction. Imposed by writing the LMIs for A + d I, so the bounds still hold.
    """

    h2: float = 0.0
    hinf: float = 0.3
    mixed: float = 0.3

    def __post_init__(self) -> None:
        for f in fields(self):
            check_positive(
                f"decay_rate_1_s.{f.name}",
                getattr(self, f.name),
                DesignConfigError,
                allow_zero=True,
            )


@dataclass(frozen=True)
class DesignConfig:
    """Everything a synthesis needs besides the airframe.

    Attributes
    ----------
    h2
        Weights of z2 (H2 objective): attitude, rates and inputs, and a small integral weight
        so that the position modes stay observable (else the H2 optimum does not stabilize).
    hinf
        Weights of z_inf (H-infinity objective): position error and its integral, plus a
        small input weight (the noise enters with the inputs, so without it the bound
        could be pushed to 0 by ever larger gains).
    lqr
        Weights of the LQR baseline (Q = diag(state)^2, R = diag(input)^2).
    constraints
        Input/output constraints (Lemmas 2 and 3).
    scaling
        State/input scaling for the solver.
    hinf_gamma
        Fixed gamma for the H-infinity design; None minimizes gamma.
    mixed_gamma
        H-infinity bound of the mixed design (Lemma 3).
    margin
        Strictness margin of the LMIs in scaled units (``M < 0`` is imposed as
        ``M <= -margin I``).
    model
        Rotor lag, loop delay and control rate of the design model (``[model]``; default:
        the paper's ideal rotors, no delay).
    robust
        Box of payload mass, cable length and rotor lag for a polytopic design
        (``[robust]``; None: nominal).
    certify
        Margins the result must certify (``[certify]``), else it is refused.
    """

    h2: Weights = field(
        default_factory=lambda: Weights(
            position=0.0,
            velocity=0.3,
            swing=0.3,
            swing_rate=0.3,
            tilt=1.0,
            tilt_rate=1.0,
            yaw=1.0,
            yaw_rate=0.3,
            integral=0.1,
            input=0.01,
        )
    )
    hinf: Weights = field(default_factory=lambda: Weights(position=1.0, integral=1.0))
    lqr: Weights = field(
        default_factory=lambda: Weights(
            position=1.0,
            velocity=0.3,
            swing=0.3,
            swing_rate=0.3,
            tilt=1.0,
            tilt_rate=0.3,
            yaw=1.0,
            yaw_rate=0.3,
            integral=0.3,
            input=0.01,
        )
    )
    constraints: Constraints = field(default_factory=Constraints)
    scaling: Scaling = field(default_factory=Scaling)
    decay_rate_1_s: DecayRates = field(default_factory=DecayRates)
    hinf_gamma: float | None = None
    mixed_gamma: float = 0.11
    margin: float = 1e-7
    model: Augmentation = field(default_factory=Augmentation)
    robust: RobustBox | None = None
    certify: Requirements = field(default_factory=Requirements)

    def __post_init__(self) -> None:
        if self.hinf_gamma is not None:
            check_positive("hinf_gamma", self.hinf_gamma, DesignConfigError)
        check_positive("mixed_gamma", self.mixed_gamma, DesignConfigError)
        check_positive("margin", self.margin, DesignConfigError)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (JSON/TOML friendly); :func:`config_from_dict` reads it back."""
        out: dict[str, Any] = {}
        for name in ("h2", "hinf", "lqr"):
            w = getattr(self, name)
            out[name] = {f.name: getattr(w, f.name) for f in fields(w)}
        c = self.constraints
        out["constraints"] = {
            "input_max_rad_s": c.input_max_rad_s,
            "outputs": dict(c.outputs),
            "alpha": c.alpha,
            "initial_error": list(c.initial_error),
            "apply_to": list(c.apply_to),
        }
        out["scaling"] = {f.name: getattr(self.scaling, f.name) for f in fields(self.scaling)}
        out["decay_rate_1_s"] = {
            f.name: getattr(self.decay_rate_1_s, f.name) for f in fields(self.decay_rate_1_s)
        }
        if self.hinf_gamma is not None:
            out["hinf_gamma"] = self.hinf_gamma
        out["mixed_gamma"] = self.mixed_gamma
        out["margin"] = self.margin
        # The sections of issue 16 only when used, so the paper's configurations read as
        # before (and older readers of a gains file still accept them).
        if self.model != Augmentation():
            out["model"] = {
                "rotor_lag_s": self.model.rotor_lag_s,
                "delay_s": self.model.delay_s,
                "control_rate_hz": self.model.control_rate_hz,
            }
        if self.robust is not None:
            out["robust"] = self.robust.to_dict()
        if self.certify != Requirements():
            out["certify"] = {f.name: getattr(self.certify, f.name) for f in fields(self.certify)}
        return out


def _section(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise DesignConfigError(f"[{where}] must be a table, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise DesignConfigError(
            f"[{where}]: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
            f"known: {', '.join(sorted(known))}"
        )
    try:
        return cls(**data)
    except DesignConfigError as exc:
        raise DesignConfigError(f"[{where}] {exc}") from None
    except TypeError as exc:
        raise DesignConfigError(f"[{where}] {exc}") from None


def config_from_dict(data: dict[str, Any]) -> DesignConfig:
    """Build a :class:`DesignConfig` from plain data; missing keys take their defaults.

    Raises
    ------
    DesignConfigError
        For an unknown key, a wrong type or a value out of range, naming the section.
    """
    if not isinstance(data, dict):
        raise DesignConfigError("a design configuration must be a table")
    sections = {
        "h2": Weights,
        "hinf": Weights,
        "lqr": Weights,
        "constraints": Constraints,
        "scaling": Scaling,
        "decay_rate_1_s": DecayRates,
        "model": Augmentation,
        "robust": RobustBox,
        "certify": Requirements,
    }
    scalars = {"hinf_gamma", "mixed_gamma", "margin"}
    unknown = sorted(set(data) - set(sections) - scalars)
    if unknown:
        raise DesignConfigError(
            f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; known: "
            f"{', '.join(sorted(set(sections) | scalars))}"
        )
    kwargs: dict[str, Any] = {}
    defaults = DesignConfig()
    for name, cls in sections.items():
        if name in data:
            # A table replaces its default whole; keys it omits take the dataclass field
            # defaults (0 for weights), so what is written is exactly what is weighed.
            kwargs[name] = _section(cls, data[name], name)
        else:
            kwargs[name] = getattr(defaults, name)
    for name in scalars:
        if name in data:
            kwargs[name] = data[name]
    try:
        return DesignConfig(**kwargs)
    except (DesignConfigError, TypeError) as exc:
        raise DesignConfigError(str(exc)) from None


def load_design_config(path: str | Path | None = None) -> DesignConfig:
    """Read a design TOML file (None: the documented defaults).

    Raises
    ------
    DesignConfigError
        If the file cannot be read, is not valid TOML, or holds an invalid configuration;
        the message names the file.
    """
    if path is None:
        return DesignConfig()
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise DesignConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise DesignConfigError(f"{path}: not a UTF-8 text file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DesignConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        return config_from_dict(data)
    except DesignConfigError as exc:
        line = _line_of_error(text, str(exc))
        where = f"{path}: line {line}" if line else str(path)
        raise DesignConfigError(f"{where}: {exc}") from None


def _line_of_error(text: str, message: str) -> int | None:
    """The 1-based line of the key an error message names (``[section] key ...`` or
    ``key ...``), found in the TOML text; None if it cannot be told."""
    import re

    m = re.match(r"\[(\w+)\]:? (?:\w+\.)?(\w+)", message) or re.match(r"()(\w+) ", message)
    if m is None:
        return None
    section, key = m.group(1), m.group(2)
    current = ""
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        header = re.match(r"\[\s*([\w.]+)\s*\]$", line)
        if header:
            current = header.group(1)
        elif current == section and re.match(rf"{re.escape(key)}\s*=", line):
            return n
    return None
