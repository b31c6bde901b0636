"""The two-axis cable-angle encoder at the attachment point (CABLE_SENSOR, component 158).

It measures the cable's direction in the quad's body frame FRD, as joint angles of a gimbal:
``d = Rx(angle_x) Ry(angle_y) e3 = (sin ay, -sin ax cos ay, cos ax cos ay)`` with ``d`` the unit
vector from the attachment point to the payload (HELPERS.md, fixed with the bridge side);
hanging straight below a level quad reads (0, 0). Each axis is an absolute encoder of
``2 ** bits`` counts per revolution: the reading is the true joint angle plus the mounting
offset plus white noise, quantized to a count; the reported angle is that count's angle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quadpayload.sim.plant.sensing.processes import DelayLine, NoiseRows, RateSampler
from quadpayload.sim.plant.sensing.realism import Realism

#: MAVLink component id of the encoder (MAV_COMP_ID_PERIPHERAL).
CABLE_SENSOR_COMPONENT = 158
#: CABLE_SENSOR.status bit 0: the reading is valid.
STATUS_VALID = 1


def joint_angles(d_frd: Sequence[float]) -> tuple[float, float]:
    """(angle_x, angle_y), rad, of a direction in the body frame FRD (any length > 0)."""
    x, y, z = (float(c) for c in d_frd)
    n = math.sqrt(x * x + y * y + z * z)
    if not (n > 0 and math.isfinite(n)):
        raise ValueError(f"cable direction must be a finite non-zero vector, got {d_frd}")
    return math.atan2(-y, z), math.asin(min(1.0, max(-1.0, x / n)))


def direction_frd(angle_x: float, angle_y: float) -> np.ndarray:
    """The unit direction of joint angles: Rx(angle_x) Ry(angle_y) e3 (FRD)."""
    sx, cx, sy, cy = math.sin(angle_x), math.cos(angle_x), math.sin(angle_y), math.cos(angle_y)
    return np.array([sy, -sx * cy, cx * cy])


def cable_direction_frd(
    alpha: float, beta: float, rot_nwu_flu: Sequence[float]
) -> tuple[float, float, float]:
    """The true attachment-to-payload direction in FRD from the paper's cable angles and the
    body-to-world rotation (row by row, :func:`quadpayload.sim.plant.kinematics.rotation`).

    rho (NWU) points from the payload to the quad, so d = -rho; d_FLU = R^T d; FRD flips y, z.
    """
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    d = (sb, ca * cb, -sa * cb)
    r = rot_nwu_flu
    f = r[0] * d[0] + r[3] * d[1] + r[6] * d[2]
    left = r[1] * d[0] + r[4] * d[1] + r[7] * d[2]
    up = r[2] * d[0] + r[5] * d[1] + r[8] * d[2]
    return f, -left, -up


@dataclass(frozen=True)
class CableReading:
    """One encoder sample: sample time (s), raw counts, counts per revolution."""

    time_s: float
    count_x: int
    count_y: int
    counts_per_rev: int
    valid: bool = True

    @property
    def angle_x_rad(self) -> float:
        return self.count_x * 2.0 * math.pi / self.counts_per_rev

    @property
    def angle_y_rad(self) -> float:
        return self.count_y * 2.0 * math.pi / self.counts_per_rev

    @property
    def time_usec(self) -> int:
        return int(round(self.time_s * 1e6))


def quantize_angle(angle_rad: float, counts_per_rev: int) -> int:
    """The count of an angle (wrapped to [-pi, pi)), rounded to the nearest."""
    a = (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
    c = int(round(a * counts_per_rev / (2.0 * math.pi)))
    half = counts_per_rev // 2
    return c - counts_per_rev if c >= half else c  # +pi wraps to -pi's count


class CableEncoder:
    """Sample rate, mounting offset, noise, quantization and latency of the encoder."""

    def __init__(self, realism: Realism, rng: np.random.Generator) -> None:
        r = realism
        self.realism = r
        self.counts_per_rev = 1 << r.cable_bits
        self.sampler = RateSampler(r.cable_rate_hz)
        self.delay: DelayLine[CableReading] = DelayLine(r.cable_latency_s)
        self._noise = NoiseRows(rng, 2)

    def due(self, now_s: float) -> bool:
        return self.sampler.due(now_s)

    def sample(self, time_s: float, d_frd: Sequence[float]) -> CableReading:
        """Read the true direction ``d_frd``; the reading becomes visible after the latency."""
        r = self.realism
        ax, ay = joint_angles(d_frd)
        ax += r.cable_offset_x_rad
        ay += r.cable_offset_y_rad
        if r.cable_noise_rad > 0:
            nx, ny = self._noise.next()
            ax += r.cable_noise_rad * nx
            ay += r.cable_noise_rad * ny
        cpr = self.counts_per_rev
        reading = CableReading(time_s, quantize_angle(ax, cpr), quantize_angle(ay, cpr), cpr)
        self.delay.push(time_s, reading)
        return reading

    def ready(self, now_s: float) -> list[CableReading]:
        """Readings that became visible since the last call (each is sent once)."""
        return self.delay.ready(now_s)
