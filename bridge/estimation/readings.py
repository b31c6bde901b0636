"""What the estimator takes and gives: readings, estimates, and its bookkeeping.

A :class:`Reading` is one sensor message in the paper frame (its kinds are those of
:mod:`.kernels`); an :class:`Estimate` is the state at one instant with its covariance;
:class:`Counters` and :class:`SensorStats` say what happened to every reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpayload.bridge.estimation import kernels as k
from quadpayload.firmware_params import QuadPayloadError

QUAD_POS, QUAD_VEL, ATTITUDE, BODY_RATES, CABLE, ACCEL = (
    k.QUAD_POS, k.QUAD_VEL, k.ATTITUDE, k.BODY_RATES, k.CABLE, k.ACCEL,
)  # fmt: skip
KIND_NAMES = ("quad_position", "quad_velocity", "attitude", "body_rates", "cable", "accel")

#: Largest magnitude accepted per component of each kind (beyond: refused as out of range):
#: 10 km, 50 m/s, any angle, 35 rad/s (a 2000 deg/s gyro), 80 deg of encoder angle, 16 g.
KIND_LIMITS = (1e4, 50.0, 4.0 * math.pi, 35.0, math.radians(80.0), 160.0)
LIMITS = np.array(KIND_LIMITS)


class EstimatorError(QuadPayloadError, ValueError):
    """A reading the estimator cannot take (malformed: a programming error, not bad data),
    or an estimate asked for before initialization."""


@dataclass(frozen=True)
class Reading:
    """One sensor reading, in the paper frame (see :mod:`.kernels` for each kind).

    Attributes
    ----------
    sensor
        The source's name (``position``, ``attitude``, ``cable``, ``imu``...): counters,
        staleness and latency are kept per sensor.
    t_s
        Sample time on the filter's clock, s.
    kinds
        What ``z`` holds, in order (e.g. ``(QUAD_POS, QUAD_VEL)``).
    z
        The values.
    std
        Their standard deviations (white noise), same length.
    valid
        False when the source itself flags the reading invalid (refused, counted).
    """

    sensor: str
    t_s: float
    kinds: tuple[int, ...]
    z: np.ndarray
    std: np.ndarray
    valid: bool = True

    def __post_init__(self) -> None:
        # Float arrays once here, so the compiled kernels take them as they are.
        z = np.asarray(self.z, dtype=float)
        std = np.asarray(self.std, dtype=float)
        kinds = tuple(int(v) for v in self.kinds)
        m = sum(k.KIND_SIZES[kind] for kind in kinds)
        if z.shape != (m,) or std.shape != (m,):
            raise EstimatorError(f"{self.sensor}: z and std need {m} entries for kinds "
                                 f"{kinds}, got {z.shape} and {std.shape}")  # fmt: skip
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "std", std)
        object.__setattr__(self, "kinds", kinds)

    def std_of(self, kind: int) -> np.ndarray:
        """The standard deviations of ``kind``'s part of the reading."""
        at = 0
        for kd in self.kinds:
            size = k.KIND_SIZES[kd]
            if kd == kind:
                return self.std[at : at + size]
            at += size
        raise EstimatorError(f"{self.sensor}: no {kind} in the reading")


@dataclass(frozen=True)
class Estimate:
    """The state estimate at one instant.

    Attributes
    ----------
    t_s
        The instant, s.
    x
        State (16, paper order and frame).
    P
        Its covariance (16 x 16), at the fusion horizon grown over the prediction.
    horizon_s
        Where the fused information ends, s.
    """

    t_s: float
    x: np.ndarray
    P: np.ndarray
    horizon_s: float

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.P), 0.0, None))


@dataclass
class SensorStats:
    """Per-sensor bookkeeping (counters are totals over the flight)."""

    received: int = 0
    fused: int = 0
    gated: int = 0
    refused: int = 0
    late: int = 0
    last_fused_s: float = -math.inf
    first_gated_s: float | None = None
    latency_s: float = 0.0
    last_innovation: np.ndarray | None = None
    last_nis: float = math.nan
    #: Running mean of NIS / degrees of freedom (about 1 for noise as configured).
    nis_ratio: float = math.nan
    kinds: tuple[int, ...] = ()


@dataclass
class Counters:
    """Totals over all sensors: what happened to every reading."""

    received: int = 0
    fused: int = 0
    gated: int = 0
    nonfinite: int = 0
    out_of_range: int = 0
    invalid: int = 0
    late: int = 0
    future: int = 0
    clock_steps: int = 0
    rollbacks: int = 0
    singular: int = 0

    @property
    def outliers_dropped(self) -> int:
        """Readings that reached the filter and were not fused as bad data."""
        return self.gated + self.nonfinite + self.out_of_range + self.invalid

    def as_dict(self) -> dict[str, int]:
        d = dict(self.__dict__)
        d["outliers_dropped"] = self.outliers_dropped
        return d
