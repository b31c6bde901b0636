"""The closed loop with what a real airframe measures: the vehicle's sensor models feeding the
bridge's estimator, the law on the estimate.

:class:`SensedState` is the ``observer`` of :func:`quadpayload.bridge.analysis.closed_loop.
simulate`. At every control update it samples the true plant with the models the simulated
vehicle runs (:mod:`quadpayload.sim.plant.sensing`: PX4's estimate with its noise, biases and
latency, the IMU, the cable encoder, the ESC telemetry; each on its own stream of the run's
seed), turns the samples that became visible into the fields of the messages a flight on the
estimate gets (ATTITUDE at the law's rate, LOCAL_POSITION_NED and HIGHRES_IMU at 50 Hz,
ESC_STATUS at 100 Hz: :data:`STREAM_RATES_HZ`; CABLE_SENSOR per encoder reading) and those
into readings with the flight's own converters
(:mod:`quadpayload.bridge.flight.sensor_inputs`), feeds
them to :class:`~quadpayload.bridge.estimation.PayloadEstimator`, and gives the law the
estimate propagated to the instant it believes the command applies, as ``fly --state-source
estimate`` does. The commands it is told go to the estimator's rotor model and through the ESCs'
command quantization (:func:`quadpayload.sim.plant.sensing.actuators.quantize_command`).

What differs from a flight: the values are float64 (the wire's float32 rounding is not
applied); the models sample at the control instants (the vehicle's telemetry pass in lockstep
with a 250 Hz law); before the estimator's first estimate (its first position, attitude and
cable readings, one latency in) the rotors hold their hover speeds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from quadpayload.bridge.estimation import EstimatorConfig, PayloadEstimator
from quadpayload.bridge.flight import sensor_inputs as si
from quadpayload.firmware_params import ParamSet
from quadpayload.sim.plant.kinematics import rotation
from quadpayload.sim.plant.model import Plant, accelerations, hover
from quadpayload.sim.plant.sensing.actuators import quantize_command
from quadpayload.sim.plant.sensing.cable_encoder import CableEncoder, cable_direction_frd
from quadpayload.sim.plant.sensing.esc import EscTelemetry
from quadpayload.sim.plant.sensing.estimate import EstimateModel
from quadpayload.sim.plant.sensing.processes import RateSampler, generators
from quadpayload.sim.plant.sensing.realism import Realism
from quadpayload.sim.plant.sensing.truth import quad_truth
from quadpayload.sim.plant.state import ALPHA, BETA, PHI, PSI, THETA

#: The streams a flight on the estimate asks the vehicle for, Hz at a 250 Hz law (what
#: :func:`quadpayload.bridge.flight.session.connect` sets with SET_MESSAGE_INTERVAL:
#: ATTITUDE at the law's rate, LOCAL_POSITION_NED and HIGHRES_IMU at up to 50 Hz, ESC_STATUS
#: at up to 100 Hz); each carries the newest estimate sample visible when it is due, a
#: sample already sent on a stream is not fused again. CABLE_SENSOR goes out as each
#: encoder reading becomes visible.
STREAM_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 250.0,
    "LOCAL_POSITION_NED": 50.0,
    "HIGHRES_IMU": 50.0,
    "ESC_STATUS": 100.0,
}

#: The white-noise and random-walk intensities ``noise_scale`` multiplies.
NOISE_FIELDS: tuple[str, ...] = (
    "pos_noise_m", "pos_rw_m_sqrt_s", "vel_noise_m_s", "att_noise_rad", "att_rw_rad_sqrt_s",
    "gyro_noise_rad_s", "gyro_rw_rad_s_sqrt_s", "accel_noise_m_s2", "accel_rw_m_s2_sqrt_s",
    "cable_noise_rad", "esc_noise_rpm",
)  # fmt: skip


def nominal_realism() -> Realism:
    """The vehicle's ``nominal`` preset (the schema's ``SIM_*`` defaults)."""
    return Realism.from_params(ParamSet.defaults())


def scaled_realism(
    base: Realism, noise_scale: float = 1.0, latency_s: float | None = None
) -> Realism:
    """``base`` with every noise and random walk times ``noise_scale`` and, when given, the
    estimate's and the cable encoder's latency set to ``latency_s``."""
    changes: dict[str, float] = {f: getattr(base, f) * noise_scale for f in NOISE_FIELDS}
    if latency_s is not None:
        changes.update(est_latency_s=latency_s, cable_latency_s=latency_s)
    return dataclasses.replace(base, **changes)


class SensedState:
    """Sensor models on the true plant -> readings -> the bridge's estimator -> the law.

    Parameters
    ----------
    nominal_plant
        The plant the bridge knows (the estimator's model and its hover speeds).
    true_plant
        The plant that flies (cable length and gravity of what the sensors see).
    realism
        The sensor models' parameters.
    seed
        The run's seed (one noise stream per model, as the vehicle draws them).
    motor_lag_s
        The rotor lag the estimator assumes, s.
    config
        The estimator's configuration (default: the flight's).
    control_period_s
        The law's period, s (the streams run at most at its rate, as a flight asks for them).
    command_delay_s
        The delay from a state sample to its command at the rotors the bridge knows of and
        predicts over, s (a flight's: half the link's TIMESYNC round trip; 0 in lockstep,
        where the vehicle waits for the command). A campaign's ``loop_delay_s`` is the delay
        it does not know of: the default 0 leaves all of it unknown.
    """

    def __init__(
        self,
        nominal_plant: Plant,
        true_plant: Plant,
        realism: Realism,
        seed: int,
        motor_lag_s: float = 0.0,
        config: EstimatorConfig | None = None,
        control_period_s: float = 0.004,
        command_delay_s: float = 0.0,
    ) -> None:
        config = config or EstimatorConfig()
        if motor_lag_s:
            config = dataclasses.replace(config, motor_lag_s=motor_lag_s)
        self.realism = r = realism
        g = generators(seed)
        self.estimate_model = EstimateModel(r, g["estimate"], g["imu"])
        self.cable = CableEncoder(r, g["cable"])
        self.esc = EscTelemetry(r, g["esc"])
        self.estimator = PayloadEstimator(nominal_plant, hover(nominal_plant).u0, config)
        self.noise = config.sensor_noise
        self._true = true_plant
        self._cable_m = true_plant.airframe.cable_length_m
        self._g = true_plant.airframe.gravity_m_s2
        self._omega_cmd_max = nominal_plant.omega_max_rad_s
        rate = 1.0 / control_period_s
        self._streams = {
            name: (RateSampler(min(hz, rate)), -math.inf) for name, hz in STREAM_RATES_HZ.items()
        }
        self.command_delay_s = float(command_delay_s)
        self.readings = 0

    # ------------------------------------------------------------------ the observer
    def state(self, t_s: float, integ) -> np.ndarray | None:
        """Sample the sensors on ``integ`` (the true plant) at ``t_s``, fuse what became
        visible, and return the estimate at ``t_s + command_delay_s``, when the bridge
        believes the command will apply (None before the first estimate)."""
        x = integ.x
        est = self.estimator
        em = self.estimate_model
        if em.due(t_s):
            qdd = integ.cached_accelerations() if hasattr(integ, "cached_accelerations") else None
            if qdd is None:
                qdd = accelerations(self._true, x, integ.omega, integ.ext_force_n)
            em.sample(quad_truth(t_s, x, qdd, self._cable_m, self._g))
        e = em.visible(t_s)
        for name, (sampler, last_t) in self._streams.items():
            if name == "ESC_STATUS" or not sampler.due(t_s) or e is None or e.time_s == last_t:
                continue
            self._streams[name] = (sampler, e.time_s)
            self.estimator.add(si.CONVERTERS[name](_message(name, e), self.noise))
            self.readings += 1
        if self.cable.due(t_s):
            xl = x.tolist()
            rot = rotation(xl[PHI], xl[THETA], xl[PSI])
            self.cable.sample(t_s, cable_direction_frd(xl[ALPHA], xl[BETA], rot))
        for c in self.cable.ready(t_s):
            msg = {"time_usec": c.time_usec, "angle_x": c.angle_x_rad, "angle_y": c.angle_y_rad,
                   "count_x": c.count_x, "count_y": c.count_y,
                   "counts_per_rev": c.counts_per_rev, "status": 1 if c.valid else 0}  # fmt: skip
            est.add(si.cable_reading(msg, self.noise))
            self.readings += 1
        if self.esc.due(t_s):
            self.esc.sample(t_s, integ.omega)
        esc_stream, esc_last = self._streams["ESC_STATUS"]
        reading = self.esc.latest
        if esc_stream.due(t_s) and reading is not None and reading.time_s != esc_last:
            self._streams["ESC_STATUS"] = (esc_stream, reading.time_s)
            est.rotor_speeds_measured(reading.time_usec * 1e-6, reading.omega_rad_s)
        est.advance(t_s)
        if not est.initialized:
            return None
        return est.estimate(t_s + self.command_delay_s, with_covariance=False).x

    def commanded(self, t_s: float, omega_rad_s: np.ndarray) -> np.ndarray:
        """A command leaves at ``t_s``: the estimator's rotor model takes it as applying
        ``command_delay_s`` later; returns what the ESCs make of it (quantized)."""
        self.estimator.command(t_s + self.command_delay_s, omega_rad_s)
        steps = self.realism.motor_steps
        if steps == 0:
            return omega_rad_s
        return quantize_command(omega_rad_s, self._omega_cmd_max, steps)

    def health(self) -> str | None:
        """Why the estimate may no longer be flown on (the flight hands back), or None."""
        return self.estimator.health() if self.estimator.initialized else None


def _message(name: str, e) -> dict[str, float]:
    """The fields of stream ``name`` the vehicle builds from estimate sample ``e``."""
    if name == "LOCAL_POSITION_NED":
        (x, y, z), (vx, vy, vz) = e.quad_position_ned, e.quad_velocity_ned
        return {"time_boot_ms": e.time_boot_ms, "x": x, "y": y, "z": z,
                "vx": vx, "vy": vy, "vz": vz}  # fmt: skip
    if name == "ATTITUDE":
        (roll, pitch, yaw), (p, q, r) = e.euler, e.rates_frd
        return {"time_boot_ms": e.time_boot_ms, "roll": roll, "pitch": pitch, "yaw": yaw,
                "rollspeed": p, "pitchspeed": q, "yawspeed": r}  # fmt: skip
    ax, ay, az = e.imu_accel_frd  # HIGHRES_IMU
    return {"time_usec": e.time_usec, "xacc": ax, "yacc": ay, "zacc": az}
