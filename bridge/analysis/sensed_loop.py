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

:func:`simulate_on_estimate` flies that loop as one compiled (numba) loop
(:mod:`.sensed_loop_kernel`), bitwise the same trajectory at about a sixth of the CPU time,
and falls back to it where the compiled loop does not reach: what campaigns on the
estimate run.

What differs from a flight: the values are float64 (the wire's float32 rounding is not
applied); the models sample at the control instants (the vehicle's telemetry pass in lockstep
with a 250 Hz law); before the estimator's first estimate (its first position, attitude and
cable readings, one latency in) the rotors hold their hover speeds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.stats import chi2

from quadpayload.bridge.analysis.closed_loop import (
    SLACK_MARGIN,
    Envelope,
    SimConfig,
    Trajectory,
    simulate,
)
from quadpayload.bridge.control.augmented_law import AugmentedLaw
from quadpayload.bridge.control.law import TrackingLaw
from quadpayload.bridge.control.reference import tabulate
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


def simulate_on_estimate(
    nominal_plant: Plant,
    true_plant: Plant,
    law: TrackingLaw | AugmentedLaw,
    reference,
    config: SimConfig,
    realism: Realism,
    seed: int,
    *,
    x0: np.ndarray | None = None,
    envelope: Envelope | None = None,
    motor_lag_s: float = 0.0,
    estimator_config: EstimatorConfig | None = None,
    command_delay_s: float = 0.0,
    compiled: bool = True,
) -> Trajectory:
    """``simulate(true_plant, law, reference, config, x0=x0, stop=envelope,
    observer=SensedState(nominal_plant, true_plant, realism, seed, ...))``, as one compiled loop
    (:mod:`.sensed_loop_kernel`) where it can: the same trajectory at about a sixth of the
    cost.

    The Python path flies what the compiled loop does not cover (a law other than a plain
    :class:`TrackingLaw` or an :class:`AugmentedLaw` on its own rotor observer, wind, input
    noise) and any run it hands back (a reading that would roll the filter back, a cable near
    slack, a plant, law or filter that refuses a state),
    so the result is always the Python path's; ``compiled=False`` asks for that path.
    """
    from quadpayload.bridge.analysis import sensed_loop_kernel as sk

    period = 1.0 / config.control_rate_hz

    def python() -> Trajectory:
        observer = SensedState(nominal_plant, true_plant, realism, seed, motor_lag_s,
                               estimator_config, period, command_delay_s)  # fmt: skip
        return simulate(true_plant, law, reference, config, x0=x0, stop=envelope,
                        observer=observer)  # fmt: skip

    augmented = type(law) is AugmentedLaw
    if (not compiled or not (augmented or type(law) is TrackingLaw) or config.windy
            or config.noise_std_rad_s > 0 or (augmented and config.rotor_telemetry)):  # fmt: skip
        return python()
    cfg = estimator_config or EstimatorConfig()
    if motor_lag_s:
        cfg = dataclasses.replace(cfg, motor_lag_s=motor_lag_s)
    n = config.n_updates
    t = np.arange(n) * period
    x_d_tab, u_d_tab = tabulate(reference, t)
    x = np.array(getattr(reference, "initial_state", x_d_tab[0]) if x0 is None else x0,
                 dtype=float)  # fmt: skip
    if x.shape != (16,) or not np.all(np.isfinite(x)):
        return python()  # the Python path says what is wrong with it
    hover_rad_s = np.array(hover(nominal_plant).u0, dtype=float)
    estimator = PayloadEstimator(nominal_plant, hover_rad_s, cfg)
    e_mixer, e_params, e_q, param_std = estimator.model_arrays()
    noise = generators(seed)
    rows = n + 1
    inputs = _kernel_inputs(realism, cfg, command_delay_s, param_std, period, noise, rows)
    omega = np.array(u_d_tab[0], dtype=float)
    ext = np.asarray(config.wind_force_n, dtype=float).copy()
    af = true_plant.airframe
    tension_min = (SLACK_MARGIN * af.payload_mass_kg * af.gravity_m_s2 if config.hybrid_cable
                   else -math.inf)  # fmt: skip
    tilt = envelope.max_tilt_rad if envelope is not None else math.pi
    err = envelope.max_error_m if envelope is not None else math.inf
    out = _outputs(n)
    lc = law.config
    law.reset()
    if augmented:
        K, Kw, Kxi, phi = law.loop_arrays(period)
        aug = law.augmentation
        law_inputs = (True, Kw, Kxi, phi, round(period, 9), aug.has_rotors)
    else:
        K, zero = law.K, np.zeros((4, 4))
        law_inputs = (False, zero, zero, zero, period, False)
    status, k = sk.run(
        K, x, omega, x_d_tab, u_d_tab, t, true_plant.mixer, ext, true_plant.params,
        1.0 / config.physics_rate_hz, config.substeps, config.delay_steps,
        float(config.motor_lag_s), true_plant.omega_max_rad_s, lc.omega_min_rad_s,
        lc.omega_max_rad_s, lc.max_dt_s, math.cos(tilt), err * err, tension_min,
        af.cable_length_m, af.gravity_m_s2, inputs["realism"], inputs["periods"],
        inputs["estimate"], inputs["imu"], inputs["cable"], inputs["esc"],
        e_mixer, e_params, e_q, estimator.n_states, hover_rad_s,
        inputs["config"], inputs["gates"], inputs["stds"], nominal_plant.omega_max_rad_s,
        *law_inputs, *out,
    )  # fmt: skip
    stopped = {sk.DONE: "", sk.STOP_TILT: "tilt", sk.STOP_ERROR: "error",
               sk.STOP_ESTIMATOR: "estimator"}.get(status)  # fmt: skip
    if stopped is None:
        return python()
    out_x, out_cmd, out_applied, out_du, out_ebar, out_sat = out
    return Trajectory(t[:k], out_x[:k], x_d_tab[:k], u_d_tab[:k], out_cmd[:k], out_applied[:k],
                      out_du[:k], out_ebar[:k], out_sat[:k], (), stopped)  # fmt: skip


def _outputs(n: int) -> tuple[np.ndarray, ...]:
    return (np.empty((n, 16)), np.empty((n, 4)), np.empty((n, 4)), np.empty((n, 4)),
            np.empty((n, 19)), np.empty((n, 4), dtype=bool))  # fmt: skip


def _normals(rng: np.random.Generator, width: int, rows: int, block: int = 256) -> np.ndarray:
    """The rows :class:`~quadpayload.sim.plant.sensing.processes.NoiseRows` would give, up
    front: whole blocks, so the stream is the same."""
    blocks = -(-rows // block)
    return rng.standard_normal((blocks * block, width))


def _kernel_inputs(realism: Realism, cfg: EstimatorConfig, command_delay_s: float,
                   param_std: np.ndarray, period_s: float, generators_: dict,
                   rows: int) -> dict[str, np.ndarray]:  # fmt: skip
    """The arrays :func:`.sensed_loop_kernel.run` reads: the models' and the filter's
    settings, the samplers' periods, the noise of each model's stream."""
    from quadpayload.bridge.analysis import sensed_filter_kernel as fk
    from quadpayload.bridge.analysis import sensed_models_kernel as mk

    r = realism
    rz = np.zeros(mk.N_REALISM)
    rz[[mk.R_EST_LATENCY, mk.R_POS_NOISE, mk.R_POS_RW, mk.R_VEL_NOISE, mk.R_ATT_NOISE,
        mk.R_ATT_RW, mk.R_GYRO_NOISE, mk.R_GYRO_RW, mk.R_ACCEL_NOISE, mk.R_ACCEL_RW,
        mk.R_CABLE_LATENCY, mk.R_CABLE_NOISE, mk.R_CABLE_OFFSET_X, mk.R_CABLE_OFFSET_Y,
        mk.R_CABLE_CPR, mk.R_ESC_NOISE, mk.R_MOTOR_STEPS]] = [
        r.est_latency_s, r.pos_noise_m, r.pos_rw_m_sqrt_s, r.vel_noise_m_s, r.att_noise_rad,
        r.att_rw_rad_sqrt_s, r.gyro_noise_rad_s, r.gyro_rw_rad_s_sqrt_s, r.accel_noise_m_s2,
        r.accel_rw_m_s2_sqrt_s, r.cable_latency_s, r.cable_noise_rad, r.cable_offset_x_rad,
        r.cable_offset_y_rad, 1 << r.cable_bits, r.esc_noise_rpm, r.motor_steps,
    ]  # fmt: skip
    # The samplers SensedState builds (RateSampler: 0 Hz samples at every call).
    rates = {mk.S_EST: r.est_rate_hz, mk.S_CABLE: r.cable_rate_hz, mk.S_ESC: r.esc_rate_hz}
    for name, index in (
        ("ATTITUDE", mk.S_ATT),
        ("LOCAL_POSITION_NED", mk.S_LPN),
        ("HIGHRES_IMU", mk.S_IMU),
        ("ESC_STATUS", mk.S_ESC_STREAM),
    ):
        rates[index] = min(STREAM_RATES_HZ[name], 1.0 / period_s)
    periods = np.zeros(7)
    for index, hz in rates.items():
        periods[index] = RateSampler(hz).period_s
    c = np.zeros(fk.N_CONFIG)
    var_l, var_m = param_std**2
    c[[fk.C_MAX_STEP, fk.C_RELIN, fk.C_MAX_FUSION_DELAY, fk.C_FUTURE_TOL, fk.C_INIT_WINDOW,
       fk.C_CONVERGE_MIN, fk.C_MAX_POS_STD, fk.C_MAX_ANGLE_STD, fk.C_MAX_SENSOR_AGE,
       fk.C_CABLE_OFFSET_STD, fk.C_POSITION_BIAS_STD, fk.C_WIND_STD, fk.C_AIR_STD,
       fk.C_VAR_LENGTH, fk.C_VAR_MASS, fk.C_LAG, fk.C_ESC_WEIGHT, fk.C_COMMAND_DELAY]] = [
        cfg.max_step_s, cfg.relinearize_s, cfg.max_fusion_delay_s, cfg.future_tolerance_s,
        cfg.init_window_s, cfg.converge_min_s, cfg.max_position_std_m, cfg.max_angle_std_rad,
        cfg.max_sensor_age_s, cfg.cable_offset_std_rad, cfg.position_bias_std_m,
        cfg.wind_force_std_n, cfg.air_velocity_std_m_s, var_l, var_m, cfg.motor_lag_s,
        cfg.esc_weight, command_delay_s,
    ]  # fmt: skip
    gates = np.array([math.nan] + [float(chi2.ppf(cfg.gate_probability, m)) for m in range(1, 7)])
    # The readings' stds as the converters make them (sensor_inputs).
    noise = cfg.sensor_noise
    stds = np.zeros((4, 6))
    stds[fk.POSITION] = [noise.position_m] * 3 + [noise.velocity_m_s] * 3
    stds[fk.ATTITUDE] = [noise.attitude_rad] * 3 + [noise.body_rate_rad_s] * 3
    stds[fk.IMU, :3] = noise.specific_force_m_s2
    q = 2.0 * math.pi / (1 << r.cable_bits)
    stds[fk.CABLE, :2] = math.hypot(noise.cable_angle_rad, q / math.sqrt(12.0))
    g = generators_
    return {
        "realism": rz, "periods": periods, "config": c, "gates": gates, "stds": stds,
        "estimate": _normals(g["estimate"], 15, rows), "imu": _normals(g["imu"], 12, rows),
        "cable": _normals(g["cable"], 2, rows) if r.cable_noise_rad > 0 else np.zeros((0, 2)),
        "esc": _normals(g["esc"], 4, rows) if r.esc_noise_rpm > 0 else np.zeros((0, 4)),
    }  # fmt: skip
