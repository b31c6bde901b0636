"""ESC telemetry: each motor's measured speed (the lagged rotor speed the physics has, plus
the ESC's measurement noise), at the ESC's rate. Feeds ESC_STATUS (291) and DroneCAN
``esc.Status``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpayload.sim.plant.sensing.processes import NoiseRows, RateSampler
from quadpayload.sim.plant.sensing.realism import Realism

RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class EscReading:
    """Measured speeds per PX4 motor: sample time (s) and rpm (rad/s for CAN alongside)."""

    time_s: float
    rpm: tuple[int, ...]

    @property
    def omega_rad_s(self) -> np.ndarray:
        return np.array(self.rpm, dtype=float) / RAD_S_TO_RPM

    @property
    def time_usec(self) -> int:
        return int(round(self.time_s * 1e6))


class EscTelemetry:
    """The ESCs' speed measurement: white rpm noise, rounded to whole rpm, never negative."""

    def __init__(self, realism: Realism, rng: np.random.Generator) -> None:
        self.noise_rpm = realism.esc_noise_rpm
        self.sampler = RateSampler(realism.esc_rate_hz)
        self._rng = rng
        self._noise: NoiseRows | None = None  # one row per sample, made at the first
        self.latest: EscReading | None = None

    def due(self, now_s: float) -> bool:
        return self.sampler.due(now_s)

    def sample(self, time_s: float, omega_px4_rad_s: np.ndarray) -> EscReading:
        """Read the motors' speeds, rad/s (PX4 order).

        In Python floats, the noise drawn in blocks (bitwise the values of one
        ``standard_normal(n_motors)`` per sample): numpy's per-call cost on four values
        dominated the ESC's share of the vehicle's tick.
        """
        rpm = [w * RAD_S_TO_RPM for w in np.asarray(omega_px4_rad_s, dtype=float).tolist()]
        sn = self.noise_rpm
        if sn > 0:
            if self._noise is None or self._noise.width != len(rpm):
                self._noise = NoiseRows(self._rng, len(rpm))
            n = self._noise.next()
            rpm = [v + sn * e for v, e in zip(rpm, n, strict=True)]
        self.latest = EscReading(time_s, tuple(int(round(max(0.0, v))) for v in rpm))
        return self.latest
