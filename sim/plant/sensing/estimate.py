"""What PX4's estimator would report: the quad's state with noise, wandering biases and
latency, at the estimator's rate; and the IMU's raw readings with theirs.

The sample time travels with each sample (``time_usec`` / ``time_boot_ms`` of ODOMETRY,
LOCAL_POSITION_NED, ATTITUDE(_QUATERNION), HIGHRES_IMU say when it was taken, as PX4's
``timestamp_sample`` does); the telemetry sends the newest sample that is at least the
latency old.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from quadpayload.sim.plant.kinematics import rotation as _rotation
from quadpayload.sim.plant.kinematics import wrap_pi
from quadpayload.sim.plant.sensing.processes import DelayLine, NoiseRows, RateSampler
from quadpayload.sim.plant.sensing.realism import Realism

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class QuadTruth:
    """The quad's exact state at one instant (MAVLink frames), as the estimate model reads it."""

    time_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    euler_rad: Vec3  # roll, pitch, yaw (MAVLink convention)
    rates_frd_rad_s: Vec3
    specific_force_frd_m_s2: Vec3


@dataclass(frozen=True)
class EstimateSample:
    """One estimator output (MAVLink frames), named as :class:`..telemetry.Snapshot`'s
    derived quantities so the same message builders serve both.

    Attributes
    ----------
    time_s
        Sample time (vehicle time since boot), s.
    quad_position_ned, quad_velocity_ned, euler, rates_frd
        Estimated position (m), velocity (m/s), attitude (rad), body rates (rad/s).
    imu_accel_frd, imu_gyro_frd
        The IMU's raw readings (m/s^2, rad/s) with their noise and biases.
    position_var_m2, velocity_var_m2_s2, attitude_var_rad2
        The variances the estimator reports (its white-noise levels; the bias it cannot know).
    """

    time_s: float
    quad_position_ned: Vec3
    quad_velocity_ned: Vec3
    euler: Vec3
    rates_frd: Vec3
    imu_accel_frd: Vec3
    imu_gyro_frd: Vec3
    position_var_m2: float
    velocity_var_m2_s2: float
    attitude_var_rad2: float

    @property
    def time_usec(self) -> int:
        return int(round(self.time_s * 1e6))

    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1e3) & 0xFFFFFFFF

    @property
    def _rot(self) -> tuple[float, ...]:
        r, p, y = self.euler
        return _rotation(r, -p, -y)


_SAMPLE_FIELDS = tuple(f.name for f in fields(EstimateSample))


def _new_sample(*values: object) -> EstimateSample:
    """``EstimateSample(*values)`` without the frozen ``__init__``'s ``object.__setattr__``
    per field (a third of the model's cost at 250 Hz): the instance dict filled at once, the
    same object otherwise (equal, frozen, repr)."""
    obj = object.__new__(EstimateSample)
    obj.__dict__.update(zip(_SAMPLE_FIELDS, values, strict=True))
    return obj


class EstimateModel:
    """Noise, random-walk biases, rate and latency of the estimate and the IMU.

    Parameters
    ----------
    realism
        The ``SIM_*`` values.
    est_rng, imu_rng
        Generators of the estimate's and the IMU's noise.
    """

    def __init__(
        self, realism: Realism, est_rng: np.random.Generator, imu_rng: np.random.Generator
    ) -> None:
        r = realism
        self.realism = r
        self.sampler = RateSampler(r.est_rate_hz)
        self.delay: DelayLine[EstimateSample] = DelayLine(r.est_latency_s)
        # Random-walk biases b(t + dt) = b(t) + N sqrt(dt) n per axis; white noise on top.
        self._pos_bias = [0.0, 0.0, 0.0]
        self._att_bias = [0.0, 0.0, 0.0]
        self._gyro_bias = [0.0, 0.0, 0.0]
        self._accel_bias = [0.0, 0.0, 0.0]
        self._last_s: float | None = None
        self._est_noise = NoiseRows(est_rng, 15)
        self._imu_noise = NoiseRows(imu_rng, 12)

    def due(self, now_s: float) -> bool:
        return self.sampler.due(now_s)

    def sample(self, truth: QuadTruth) -> EstimateSample:
        """Take the sample of ``truth`` (biases walk on since the last one); it becomes
        visible ``est_latency_s`` later."""
        t = truth
        return self.sample_of(
            t.time_s,
            t.position_ned_m,
            t.velocity_ned_m_s,
            t.euler_rad,
            t.rates_frd_rad_s,
            t.specific_force_frd_m_s2,
        )

    def sample_of(
        self, time_s: float, p: Vec3, v: Vec3, e: Vec3, w: Vec3, f: Vec3
    ) -> EstimateSample:
        """:meth:`sample` of the :class:`QuadTruth` with these fields, without building it
        (the vehicle's tick has the values at hand).

        In Python floats, with the noise drawn in blocks, in one function: this runs at up
        to 250 Hz inside the vehicle's tick, where numpy's per-call cost on 3-vectors (and
        Python's per call) would dominate.
        """
        r = self.realism
        last = self._last_s
        dt = 0.0 if last is None else max(0.0, time_s - last)
        self._last_s = time_s
        sq = math.sqrt(dt)
        n = self._est_noise.next()
        m = self._imu_noise.next()
        pb, ab, gb, accb = self._pos_bias, self._att_bias, self._gyro_bias, self._accel_bias
        # grouped as N * sqrt(dt) * n, one draw per axis
        kp, ka = r.pos_rw_m_sqrt_s * sq, r.att_rw_rad_sqrt_s * sq
        kg, kf = r.gyro_rw_rad_s_sqrt_s * sq, r.accel_rw_m_s2_sqrt_s * sq
        pb[0] += kp * n[9]
        pb[1] += kp * n[10]
        pb[2] += kp * n[11]
        ab[0] += ka * n[12]
        ab[1] += ka * n[13]
        ab[2] += ka * n[14]
        gb[0] += kg * m[6]
        gb[1] += kg * m[7]
        gb[2] += kg * m[8]
        accb[0] += kf * m[9]
        accb[1] += kf * m[10]
        accb[2] += kf * m[11]
        sp, sv, sa = r.pos_noise_m, r.vel_noise_m_s, r.att_noise_rad
        sg, sf = r.gyro_noise_rad_s, r.accel_noise_m_s2
        r0, r1, r2 = w[0] + sg * m[0], w[1] + sg * m[1], w[2] + sg * m[2]
        s = _new_sample(
            time_s,
            (p[0] + pb[0] + sp * n[0], p[1] + pb[1] + sp * n[1], p[2] + pb[2] + sp * n[2]),
            (v[0] + sv * n[3], v[1] + sv * n[4], v[2] + sv * n[5]),
            (
                e[0] + ab[0] + sa * n[6],
                e[1] + ab[1] + sa * n[7],
                wrap_pi(e[2] + ab[2] + sa * n[8]),
            ),
            (r0, r1, r2),
            (f[0] + accb[0] + sf * m[3], f[1] + accb[1] + sf * m[4], f[2] + accb[2] + sf * m[5]),
            (r0 + gb[0], r1 + gb[1], r2 + gb[2]),
            sp * sp,
            sv * sv,
            sa * sa,
        )
        self.delay.push(time_s, s)
        return s

    def visible(self, now_s: float) -> EstimateSample | None:
        """The newest sample at least the latency old (None before the first)."""
        return self.delay.visible(now_s)
