"""Parameters of the payload-state estimator: noise, gates, timing and health bounds.

Frozen and validated on construction, SI units in every name. The defaults are tuned for the
simulated vehicle's ``nominal`` realism (docs/estimation.md gives the figures they reach).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

from quadpayload.firmware_params import QuadPayloadError


class EstimatorConfigError(QuadPayloadError, ValueError):
    """An estimator parameter is out of range (names it and the range)."""


def _positive(obj: object, name: str) -> None:
    value = getattr(obj, name)
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and value > 0):
        raise EstimatorConfigError(
            f"{type(obj).__name__}.{name} must be a positive finite number, got {value!r}"
        )


#: Instants closer than this are one for the filter (no prediction between them), s: the
#: readings of one vehicle tick then share one prediction step.
SAME_INSTANT_S = 2.5e-4
#: While readings stream in, the fused state rests at the newest reading's instant (the
#: estimate is propagated from there); a gap this long with nothing to fuse is predicted
#: over, so the covariance grows while the sensors are silent, s.
IDLE_PREDICT_S = 0.01
#: Readings kept per sensor before the first estimate (it starts from the newest ones).
LATEST_KEPT = 64


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the readings the filter fuses (white noise assumed).

    Attributes
    ----------
    position_m, velocity_m_s
        Quad position and velocity from PX4's estimate (LOCAL_POSITION_NED / ODOMETRY).
    attitude_rad, body_rate_rad_s
        Euler angles and body rates (ATTITUDE / ATTITUDE_QUATERNION / ODOMETRY).
    cable_angle_rad
        Each encoder angle (quantization and noise).
    specific_force_m_s2
        Accelerometer (HIGHRES_IMU), vibration included.
    """

    position_m: float = 0.01
    velocity_m_s: float = 0.03
    attitude_rad: float = 0.005
    body_rate_rad_s: float = 0.005
    cable_angle_rad: float = 0.0015
    specific_force_m_s2: float = 0.15

    def __post_init__(self) -> None:
        for f in fields(self):
            _positive(self, f.name)


@dataclass(frozen=True)
class ProcessNoise:
    """Spectral densities of white noise on the generalized accelerations.

    Covers what the model leaves out (wind, parameter errors, rotor-speed errors); each
    (coordinate, rate) pair gets q [[dt^3/3, dt^2/2], [dt^2/2, dt]].

    Attributes
    ----------
    payload_m2_s3
        On xP'', yP'', zP''.
    cable_rad2_s3
        On alpha'', beta''.
    attitude_rad2_s3
        On phi'', theta'', psi''.
    cable_offset_rad2_s
        Random walk of the cable encoder's mounting offsets (nearly constant).
    position_bias_m2_s
        Random walk of the bias of the quad position the autopilot reports (an EKF2-like
        estimate drifts; unobservable here, so it widens the payload position's covariance
        as it would widen the true error).
    cable_length_m2_s, payload_mass_kg2_s
        Random walks of the cable length and the payload mass (slowly varying: a cable
        stretching, a payload picked up; 1 mm and 1 g per sqrt(s)).
    wind_force_n2_s
        Random walk of the wind's force on the payload, where it is estimated
        (:attr:`EstimatorConfig.wind_force_std_n`): gusts of about 0.03 N changing over
        seconds (the harsh preset's Dryden turbulence on the payload's drag area).
    air_velocity_m2_s3
        Random walk of the air's velocity, where it is estimated
        (:attr:`EstimatorConfig.air_velocity_std_m_s`): the gusts on the quad's drag.
    """

    payload_m2_s3: float = 0.005
    cable_rad2_s3: float = 0.0002
    attitude_rad2_s3: float = 0.05
    cable_offset_rad2_s: float = 1e-8
    position_bias_m2_s: float = 1.7e-6
    cable_length_m2_s: float = 1e-6
    payload_mass_kg2_s: float = 1e-6
    wind_force_n2_s: float = 5e-4
    air_velocity_m2_s3: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _positive(self, f.name)


@dataclass(frozen=True)
class EstimatorConfig:
    """How the estimator runs and when it declares itself unfit to fly.

    Attributes
    ----------
    sensor_noise, process_noise
        See :class:`SensorNoise`, :class:`ProcessNoise`.
    gate_probability
        A reading whose NIS exceeds the chi-square quantile of this probability (for its
        size) is dropped as an outlier and counted.
    max_step_s
        Longest prediction sub-step, s.
    relinearize_s
        The dynamics Jacobian is re-evaluated when it is this old, s (it changes with the
        attitude and cable angles, slowly against the control period).
    history_s
        Readings up to this much older than the fusion horizon are still fused (roll back and
        re-predict); older ones are refused as late and counted, s.
    max_fusion_delay_s
        The fusion horizon trails "now" by the largest recent sensor latency, at most this, s.
    future_tolerance_s
        A reading stamped more than this after "now" is refused (clock step), s.
    max_clock_jump_s
        "now" advancing by more than this at once is a clock step: refused, counted, and the
        estimator hands back, s.
    init_window_s
        Initialization needs one reading of every required sensor within this span, s.
    converge_min_s
        Flight is refused until the filter has run this long after initialization, s.
    converged_position_std_m, converged_angle_std_rad
        ... and the payload position / cable angle standard deviations are below these.
    max_position_std_m, max_angle_std_rad
        In flight, a standard deviation beyond these hands back with reason "estimator".
    max_sensor_age_s
        A required sensor not fused for this long hands back with reason "estimator", s.
    motor_lag_s
        First-order rotor time constant the input model assumes for commanded speeds, s.
    cable_offset_std_rad
        Prior standard deviation of the encoder's mounting offset per axis, rad: estimated
        with the state (weakly observable; the uncertainty keeps the covariance honest).
    position_bias_std_m
        Prior standard deviation of the reported quad position's bias per axis, m.
    cable_length_std_m, payload_mass_std_kg
        Prior standard deviations of the cable length and payload mass about the airframe's
        values, estimated with the state (0: taken as known). None (the default): 15 % of
        the cable length and 25 % of the payload mass, so that two standard deviations
        cover the robust design's box (0.7-1.3x cable, 0.5-1.5x payload). The cable length
        is observable only while the cable swings (the pendulum's dynamics); the mass
        through the thrust the ESC speeds give against the quad's acceleration, hover
        included.
    wind_force_std_n
        Prior standard deviation of a steady force on the payload per axis, N (wind drag):
        0 (the default, calm air) leaves it out of the filter; above 0 it is estimated, a
        random walk (three more states), from the cable's lean against the model's.
    momentum_drag_1_s
        The quad's linear drag as an acceleration per airspeed, 1/s, on the airframe's
        whole mass: PX4 EKF2's propeller momentum drag EKF2_MCOEF. 0 (the default: the
        simulated vehicle's nominal air, no drag) leaves it out; a real airframe's is about
        PX4's default 0.15, which the ``harsh`` grade and vehicle preset use.
    air_velocity_std_m_s
        Prior standard deviation of the air's horizontal velocity per axis, m/s: 0 (the
        default) takes the air as still; above 0 (with the wind's force and the momentum
        drag, which it acts through) it is estimated, a random walk (two more states), from
        the quad's drag: in a breeze the drag pushes the quad downwind by k v_air.
    esc_weight
        Share of an ESC sample's difference from the rotor model that is believed (0..1].
    """

    sensor_noise: SensorNoise = SensorNoise()
    process_noise: ProcessNoise = ProcessNoise()
    gate_probability: float = 0.9999
    max_step_s: float = 0.004
    relinearize_s: float = 0.02
    history_s: float = 0.3
    max_fusion_delay_s: float = 0.12
    future_tolerance_s: float = 0.05
    max_clock_jump_s: float = 0.5
    init_window_s: float = 0.1
    converge_min_s: float = 0.5
    converged_position_std_m: float = 0.03
    converged_angle_std_rad: float = math.radians(1.0)
    max_position_std_m: float = 0.15
    max_angle_std_rad: float = math.radians(5.0)
    max_sensor_age_s: float = 0.5
    motor_lag_s: float = 0.0
    esc_weight: float = 0.5
    cable_offset_std_rad: float = 0.005
    position_bias_std_m: float = 0.002
    cable_length_std_m: float | None = None
    payload_mass_std_kg: float | None = None
    wind_force_std_n: float = 0.0
    momentum_drag_1_s: float = 0.0
    air_velocity_std_m_s: float = 0.0

    def __post_init__(self) -> None:
        if not (0.5 < self.gate_probability < 1.0):
            raise EstimatorConfigError(
                f"gate_probability must be within (0.5, 1), got {self.gate_probability!r}"
            )
        for name in ("max_step_s", "relinearize_s", "history_s", "max_fusion_delay_s",
                     "future_tolerance_s", "max_clock_jump_s", "init_window_s",
                     "converged_position_std_m", "converged_angle_std_rad",
                     "max_position_std_m", "max_angle_std_rad", "max_sensor_age_s",
                     "cable_offset_std_rad", "position_bias_std_m"):  # fmt: skip
            _positive(self, name)
        for name in ("converge_min_s", "motor_lag_s", "momentum_drag_1_s", "air_velocity_std_m_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise EstimatorConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("cable_length_std_m", "payload_mass_std_kg", "wind_force_std_n"):
            value = getattr(self, name)
            if value is not None and not (
                isinstance(value, int | float) and math.isfinite(value) and value >= 0
            ):
                raise EstimatorConfigError(
                    f"{name} must be None or a finite number >= 0, got {value!r}"
                )
        if self.air_velocity_std_m_s > 0 and not (
            self.momentum_drag_1_s > 0 and self.wind_force_std_n
        ):
            raise EstimatorConfigError(
                "air_velocity_std_m_s > 0 needs the drag it acts through "
                "(momentum_drag_1_s > 0) and the wind's force states (wind_force_std_n > 0)"
            )
        if not (isinstance(self.esc_weight, int | float) and 0.0 < self.esc_weight <= 1.0):
            raise EstimatorConfigError(f"esc_weight must be within (0, 1], got {self.esc_weight!r}")
        if self.max_fusion_delay_s >= self.history_s:
            raise EstimatorConfigError("max_fusion_delay_s must be below history_s")

    @classmethod
    def for_grade(cls, grade: str, **overrides: object) -> EstimatorConfig:
        """The configuration for an airframe's sensing grade, the vehicle's ``--realism``
        presets (docs/vehicle.md gives their sources): ``nominal`` (RTK-grade position,
        12-bit encoder, calm air: the defaults) or ``harsh`` (plain GNSS smoothed by EKF2,
        10-bit encoder, a breeze with turbulence on the payload). ``overrides`` replace
        fields (e.g. ``motor_lag_s``).

        Harsh: the readings' noise is the vehicle's (position 0.3 m, velocity 0.1 m/s,
        attitude 15 mrad, gyro 8 mrad/s, encoder 5 mrad white plus a 10-bit count's
        quantization, accelerometer 0.06 m/s^2 plus the rotor-speed error of the specific
        force's prediction); the wind's drag on the payload (about 0.04 N, 0.8 m/s^2 on the
        paper's 50 g payload, changing with the gusts) is estimated as a force on the
        payload (a random walk), seen in the cable's steady lean, and the payload's process
        noise covers the rest; the position bias walks 5 cm/sqrt(s); the encoder's mounts
        are rougher (20 mrad). The cable length and payload mass are taken as known there:
        the gusts would be read as them. The convergence and hand-back
        bounds are widened to what such sensing can settle (the payload's position to 10 cm
        before flight, 0.5 m at most in flight).
        """
        if grade == "nominal":
            return dataclasses.replace(cls(), **overrides)
        if grade != "harsh":
            raise EstimatorConfigError(f"unknown sensing grade {grade!r} (nominal or harsh)")
        quantum = 2.0 * math.pi / 1024
        base = cls(
            sensor_noise=SensorNoise(
                position_m=0.3, velocity_m_s=0.1, attitude_rad=0.015, body_rate_rad_s=0.008,
                cable_angle_rad=math.hypot(0.005, quantum / math.sqrt(12.0)),
                specific_force_m_s2=0.3,
            ),
            process_noise=ProcessNoise(
                payload_m2_s3=1.0, cable_rad2_s3=0.05, attitude_rad2_s3=0.5,
                position_bias_m2_s=0.05**2,
            ),
            cable_offset_std_rad=0.03, position_bias_std_m=0.05,
            converged_position_std_m=0.10, converged_angle_std_rad=math.radians(2.0),
            max_position_std_m=0.5, max_angle_std_rad=math.radians(8.0),
            cable_length_std_m=0.0, payload_mass_std_kg=0.0, wind_force_std_n=0.05,
            momentum_drag_1_s=0.15, air_velocity_std_m_s=5.0,
        )  # fmt: skip
        return dataclasses.replace(base, **overrides)
