"""The flight's state from the estimator: MAVLink messages in, the law's 16-state out.

:class:`EstimatedState` feeds every sensor message the bridge receives to
:class:`~quadpayload.bridge.estimation.PayloadEstimator` as a reading at its sample time,
registers every motor command at the instant it applies, and gives the law the estimate
propagated to that instant. Its log (``estimator.csv``, :mod:`.estimator_log`) holds the
estimate, standard deviations, covariance and innovations of every control step.

Time: readings carry the vehicle's sample time. "Now" on the vehicle's clock is the
companion's clock plus the TIMESYNC offset (vehicle minus companion, measured at connection)
while that agrees with the stamps (never behind the newest one, at most
``VehicleClock.max_lead_s`` ahead); a vehicle whose clock does not run with ours (lockstep)
breaks that agreement at once, and "now" is then the newest sample time seen. A command
applies at now + the link's one-way delay.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.estimation import (
    ACCEL,
    ATTITUDE,
    BODY_RATES,
    CABLE,
    QUAD_POS,
    QUAD_VEL,
    Estimate,
    EstimatorConfig,
    PayloadEstimator,
    Reading,
)
from quadpayload.bridge.flight import sensor_inputs as si
from quadpayload.bridge.flight.config import STATE_SOURCES, FlightError  # noqa: F401 - re-exported
from quadpayload.bridge.flight.estimator_log import ESTIMATOR_FILE, EstimatorLog
from quadpayload.firmware_params import QuadPayloadError

log = logging.getLogger(__name__)

#: Quad telemetry the estimator fuses (ODOMETRY and ATTITUDE_QUATERNION carry the same PX4
#: estimate again: fusing both would count it twice).
DEFAULT_INPUTS: tuple[str, ...] = ("LOCAL_POSITION_NED", "ATTITUDE", "HIGHRES_IMU")
#: Without a cable sensor: the cable angle std the estimate must reach before flight, rad.
NO_SENSOR_ANGLE_STD = math.radians(4.0)
#: The message whose arrival closes a vehicle tick and triggers a control step.
TICK_MESSAGE = "ATTITUDE"


@dataclass
class VehicleClock:
    """ "Now" on the vehicle's clock, from the TIMESYNC offset or the newest sample time.

    Parameters
    ----------
    offset_s
        Vehicle minus companion clock from TIMESYNC (None: unknown).
    max_lead_s
        How far "now" from the offset may run ahead of the newest stamp before the offset is
        declared not to hold (a lockstep vehicle), s.
    """

    offset_s: float | None = None
    max_lead_s: float = 0.25
    max_jump_s: float = 0.5
    newest_stamp_s: float = -math.inf
    offset_holds: bool = True
    on_change: Callable[[str], None] | None = None
    jumps_ignored: int = 0
    tick_s: float | None = None
    _last: tuple[float, float] = (-math.inf, -math.inf)
    _ticks: int = 0

    def stamp(self, t_s: float) -> None:
        """A sample time seen; one more than ``max_jump_s`` past the newest is not believed
        (a corrupted stamp, or a clock step: the estimator then sees its readings as coming
        from the future and refuses them, which ends the flight as its sensors go stale)."""
        newest = self.newest_stamp_s
        if t_s > newest:
            if math.isfinite(newest) and t_s - newest > self.max_jump_s:
                self.jumps_ignored += 1
                return
            self.newest_stamp_s = t_s

    def now_s(self, companion_now_s: float, tick_stamp_s: float | None = None) -> float:
        """ "Now" on the vehicle clock when the tick message (stamped ``tick_stamp_s``) came.

        Without a holding offset: the newest stamp, but never less than the previous "now"
        advanced by the tick message's own stamp step (the vehicle's time per tick), so it
        keeps moving when the newest stamp happens not to (sensors' latencies differ).
        """
        newest = self.newest_stamp_s
        now = newest
        from_offset = False
        if self.offset_s is not None and self.offset_holds and math.isfinite(newest):
            now = companion_now_s + self.offset_s
            lead = now - newest
            if -0.01 <= lead <= self.max_lead_s:
                now = max(now, newest)
                from_offset = True
            else:
                self.offset_holds = False
                now = newest
                if self.on_change is not None:
                    self.on_change(f"the TIMESYNC offset does not hold ({lead * 1e3:+.0f} ms "
                                   "from the newest stamp): a lockstep vehicle? Now = the "
                                   "newest sample time from here on")  # fmt: skip
        if tick_stamp_s is not None and math.isfinite(tick_stamp_s):
            # The tick message may repeat its sample (an estimate slower than the ticks): the
            # vehicle's time per tick is its stamp step over the ticks it took.
            last_now, last_tick = self._last
            self._ticks += 1
            step = tick_stamp_s - last_tick
            if math.isfinite(last_now) and 0.0 < step <= self.max_jump_s:
                per_tick = step / self._ticks
                old = per_tick if self.tick_s is None else self.tick_s
                self.tick_s = 0.8 * old + 0.2 * per_tick
                self._ticks = 0
            # The floor is for the newest stamp alone: the offset's "now" is the vehicle's
            # time already, and a floor on it would ratchet it ahead by every backlog of
            # ticks a companion stall leaves (each one read at the stall's end).
            if (not from_offset and math.isfinite(last_now) and self.tick_s is not None
                    and step >= 0.0):  # fmt: skip
                now = max(now, min(last_now + self.tick_s, newest + self.max_lead_s))
            if step != 0.0 or not math.isfinite(last_tick):
                last_tick = tick_stamp_s
            self._last = (now, last_tick)
        return now


@dataclass
class EstimatedState:
    """Messages -> readings -> estimator -> the state the law gets.

    Parameters
    ----------
    estimator
        The filter (its plant and configuration).
    model_order
        PX4 motor index of each model rotor (ESC_STATUS is in PX4 order).
    cable
        The cable sensor's input (``--cable-sensor``).
    noise
        Reading noise for the quad's telemetry (from the estimator's configuration).
    clock
        The vehicle clock.
    command_delay_s
        From sending a command to it applying on the vehicle, s.
    inputs
        Quad telemetry fused (names of :data:`sensor_inputs.CONVERTERS`).
    system_id
        Only messages from this MAVLink system are taken.
    log_path
        Where ``estimator.csv`` goes (None: no log).
    omega_max_rad_s
        Rotor speed of a full command (commands are normalized), rad/s.
    esc_only
        The commands are not rotor speeds (``fly --output rates``: body rates and thrust for
        PX4's rate loop): the filter predicts with the ESCs' measured speeds alone, the flight
        waits for ESC_STATUS and ends (reason "estimator") when it goes stale.
    esc_max_age_s
        With ``esc_only``: ESC_STATUS older than this (behind the newest sample time) is
        stale, s.
    """

    estimator: PayloadEstimator
    model_order: tuple[int, ...]
    cable: si.CableSensorInput
    clock: VehicleClock = field(default_factory=VehicleClock)
    command_delay_s: float = 0.0
    inputs: tuple[str, ...] = DEFAULT_INPUTS
    system_id: int | None = None
    log_path: str | Path | None = None
    omega_max_rad_s: float = 1.0
    esc_only: bool = False
    esc_max_age_s: float = 0.25
    malformed: int = 0
    repeats: int = 0
    esc_samples: int = 0
    last: Estimate | None = None

    def __post_init__(self) -> None:
        self.noise = self.estimator.config.sensor_noise
        self._converters = {name: si.CONVERTERS[name] for name in self.inputs}
        self.log = EstimatorLog(self.log_path) if self.log_path is not None else None
        self._last_t: dict[tuple, float] = {}
        self.last_esc_s = -math.inf
        self._last_apply_s = -math.inf

    @classmethod
    def build(
        cls,
        plant: Any,
        hover_rad_s: np.ndarray,
        model_order: tuple[int, ...],
        cable_sensor: str,
        config: EstimatorConfig | None = None,
        **kwargs: Any,
    ) -> EstimatedState:
        """An estimator for ``plant`` with the cable sensor named by ``--cable-sensor``."""
        config = config or EstimatorConfig()
        cable = si.CABLE_SENSORS[cable_sensor](config.sensor_noise, kwargs.get("system_id"))
        required = [si.POSITION, si.ATTITUDE_SENSOR]
        if cable_sensor != "none":
            required.append(si.CABLE_SENSOR)
        else:
            # The swing is observable through the quad's motion only, weakly at hover (the
            # angle's std settles near 2.6 deg there, docs/estimation.md): bounds to match.
            config = dataclasses.replace(
                config,
                converged_angle_std_rad=max(config.converged_angle_std_rad, NO_SENSOR_ANGLE_STD),
                max_angle_std_rad=max(config.max_angle_std_rad, 2 * NO_SENSOR_ANGLE_STD),
            )  # fmt: skip
        est = PayloadEstimator(plant, hover_rad_s, config, required=required)
        return cls(est, tuple(model_order), cable, **kwargs)

    # -- input --------------------------------------------------------------------------
    def on_message(self, msg: Any) -> None:
        """Take a message if it carries a reading (others are ignored)."""
        kind = msg.get_type()
        if self.system_id is not None and msg.get_srcSystem() != self.system_id:
            return
        try:
            cable = self.cable.from_message(msg)
            if cable is not None:
                self._add(cable)
                return
            conv = self._converters.get(kind)
            if conv is not None:
                out = conv(msg, self.noise)
                for r in out if isinstance(out, list) else (out,):
                    self._add(r)
            elif kind == "ESC_STATUS":
                t = si.sample_time_s(msg)
                self.clock.stamp(t)
                if self.estimator.rotor_speeds_measured(
                    t, si.esc_speeds_rad_s(msg, self.model_order)
                ):
                    self.esc_samples += 1
                    self.last_esc_s = t
        except (AttributeError, KeyError, TypeError, ValueError, IndexError):
            self.malformed += 1

    def _add(self, reading: Any) -> None:
        # A stream faster than its source repeats the sample: fuse it once.
        key = (reading.sensor, reading.kinds)
        if self._last_t.get(key) == reading.t_s:
            self.repeats += 1
            return
        self._last_t[key] = reading.t_s
        if reading.valid and math.isfinite(reading.t_s):
            self.clock.stamp(reading.t_s)
        self.estimator.add(reading)

    def poll(self) -> None:
        for r in self.cable.poll():
            self._add(r)

    # -- output -------------------------------------------------------------------------
    def advance(self, companion_now_s: float, tick_msg: Any = None) -> float:
        """Fuse up to the horizon; returns the instant the next command applies (vehicle s).

        ``tick_msg`` is the message that triggered the step (its stamp paces "now" on a
        lockstep vehicle). The link's delay counts only on a vehicle whose clock runs with
        ours: a lockstep vehicle waits for the command at the instant it sent its telemetry.
        """
        tick = None
        if tick_msg is not None:
            try:
                tick = si.sample_time_s(tick_msg)
            except (AttributeError, KeyError, TypeError, ValueError):
                tick = None
        now = self.clock.now_s(companion_now_s, tick)
        if math.isfinite(now):
            self.estimator.advance(now)
        t_apply = now + (self.command_delay_s if self.clock.offset_holds else 0.0)
        # After the previous one: commands apply in the order they are sent, and the law's
        # time must run forwards (it would not when the offset stops holding and the link's
        # delay drops out of the sum, or when "now" is a repeated stamp).
        if t_apply <= self._last_apply_s:
            t_apply = self._last_apply_s + 1e-6
        self._last_apply_s = t_apply
        return t_apply

    def state(self, t_apply_s: float) -> np.ndarray:
        """The estimate at ``t_apply_s`` (16, paper order); its covariance is propagated
        only for the log, after the command has left (:meth:`write_log`)."""
        self.last = self.estimator.estimate(t_apply_s, with_covariance=False)
        return self.last.x

    def command_sent(self, t_apply_s: float, u_px4: np.ndarray) -> None:
        """A normalized command (PX4 motor order) that applies from ``t_apply_s`` on (not
        taken with ``esc_only``)."""
        if self.esc_only:
            return
        u = np.asarray(u_px4, dtype=float)
        self.estimator.command(t_apply_s, u[list(self.model_order)] * self.omega_max_rad_s)

    def converged_by(self, deadline_s: float, now_s: float) -> bool:
        """Whether the estimate has converged; past ``deadline_s`` (the caller's clock) a
        :class:`FlightError` saying why not: flight is refused before convergence."""
        reason = self.not_ready()
        if reason is not None and now_s > deadline_s:
            raise FlightError(f"the estimator did not converge in time ({reason}); flight "
                              "refused")  # fmt: skip
        return reason is None

    def counters(self) -> dict[str, int]:
        return self.estimator.counters.as_dict()

    def learned_airframe(self, airframe: Any) -> tuple[Any, dict[str, float]]:
        """``airframe`` with the payload mass and cable length the filter has learned (its
        posterior means: the airframe's own values while nothing was learned), and those
        values with their stds. An airframe the learned values would make invalid is
        returned unchanged (the values then say so under ``refused``)."""
        p = self.estimator.parameters()
        learned = {k: p[k] for k in ("payload_mass_kg", "payload_mass_std_kg",
                                     "cable_length_m", "cable_length_std_m")}  # fmt: skip
        try:
            new = dataclasses.replace(airframe, payload_mass_kg=p["payload_mass_kg"],
                                      cable_length_m=p["cable_length_m"])  # fmt: skip
        except QuadPayloadError as exc:
            return airframe, {**learned, "refused": str(exc)}
        return new, learned

    def not_ready(self) -> str | None:
        """Why the flight may not engage yet (None: converged)."""
        est = self.estimator
        if self.esc_only and self.esc_samples == 0:
            return ("waiting for ESC_STATUS: with rate setpoints the rotor speeds come from the "
                    "ESCs alone")  # fmt: skip
        if not est.initialized:
            missing = [n for n in est.required if n not in est.sensors]
            return ("waiting for " + ", ".join(missing) + " readings") if missing else (
                "waiting for consistent first readings")  # fmt: skip
        return est.convergence()

    def health(self) -> str | None:
        """Why the estimate may no longer be flown on (None: healthy)."""
        if self.esc_only and self.esc_samples:
            age = self.clock.newest_stamp_s - self.last_esc_s
            if age > self.esc_max_age_s:
                return (f"ESC_STATUS stale ({1e3 * age:.0f} ms behind the newest reading): the "
                        "rotor speeds are unknown")  # fmt: skip
        return self.estimator.health()

    def write_log(self, t_m: float) -> None:
        """Log the step: the estimate the law got, with its covariance at that instant."""
        if self.log is not None and self.last is not None:
            # The covariance alone: the state was propagated for the law already.
            est = self.estimator
            P = est.covariance(self.last.t_s)
            self.log.write(t_m, Estimate(self.last.t_s, self.last.x, P, est.t_s), est)

    def close(self) -> dict[str, int]:
        """Close the log; returns the final counters."""
        if self.log is not None:
            self.log.close()
        return self.counters()


def warm_up(plant: Any, hover: Any) -> None:
    """Run every estimator kernel once (each reading layout compiles its own specialization),
    so the first control steps do not pay for loading the machine code."""
    from quadpayload.bridge.estimation import kernels as k

    est = PayloadEstimator(plant, hover.u0, required=(si.POSITION, si.ATTITUDE_SENSOR))
    x, omega = hover.x0, hover.u0
    layouts = {si.POSITION: (QUAD_POS, QUAD_VEL), si.ATTITUDE_SENSOR: (ATTITUDE, BODY_RATES),
               si.CABLE_SENSOR: (CABLE,), si.IMU: (ACCEL,)}  # fmt: skip
    for i in range(3):
        t = 0.004 * i
        for name, kinds in layouts.items():
            m = sum(k.KIND_SIZES[kd] for kd in kinds)
            z = np.empty(m)
            k.measure_stack(kinds, x, omega, plant.mixer, plant.params, z)
            est.add(Reading(name, t, kinds, z, np.full(m, 0.01)))
        est.command(t, omega)
        est.advance(t + 0.004)
        if est.initialized:
            est.estimate(t + 0.008)


def nominal_motor_lag_s() -> float:
    """The airframe's nominal rotor time constant, s: the one the default flight design's
    model assumes (``robust-mixed``: ``designs/robust.toml``, ``[model] rotor_lag_s``). The
    estimator assumes it for commanded speeds unless told otherwise (``fly --motor-lag``):
    assuming instant rotors on a lagging airframe (0 for 30 ms) made the real-time flight on
    the estimate diverge within 0.3 s of engagement."""
    from quadpayload.bridge.control.design import load_design_config
    from quadpayload.bridge.control.flight_designs import (
        AUGMENTED,
        DEFAULT_FLIGHT_DESIGN,
        DESIGN_DIR,
    )

    return load_design_config(DESIGN_DIR / AUGMENTED[DEFAULT_FLIGHT_DESIGN][1]).model.rotor_lag_s


def for_session(
    session: Any,
    cable_sensor: str,
    motor_lag_s: float | None = None,
    log_dir: str | Path | None = None,
    say: Callable[[str], None] | None = None,
    config: EstimatorConfig | None = None,
    esc_only: bool = False,
) -> EstimatedState:
    """The estimator for a connected vehicle (:class:`~.session.Session`): its airframe, the
    TIMESYNC offset and round trip, the cable sensor named by ``--cable-sensor``;
    ``esc_only`` for commands that are not rotor speeds (:class:`EstimatedState`)."""
    from quadpayload.sim.plant.model import Plant, hover

    say = say or log.info
    config = config or EstimatorConfig()
    if motor_lag_s is None:
        motor_lag_s = nominal_motor_lag_s()
    config = dataclasses.replace(config, motor_lag_s=motor_lag_s)
    plant = Plant.from_airframe(session.airframe)
    ts = session.timesync
    clock = VehicleClock(offset_s=None if ts is None else ts.offset_s, on_change=say)
    h = hover(plant)
    warm_up(plant, h)
    state = EstimatedState.build(
        plant, h.u0, session.airframe.model_order, cable_sensor, config,
        omega_max_rad_s=session.airframe.omega_max_rad_s,
        clock=clock, command_delay_s=0.0 if ts is None else ts.rtt_s / 2,
        system_id=session.conn.target_system, esc_only=esc_only,
        log_path=None if log_dir is None else Path(log_dir) / ESTIMATOR_FILE,
    )  # fmt: skip
    rotors = "ESC_STATUS alone" if esc_only else "ESC_STATUS where sent, else the commands"
    if not esc_only:
        rotors += f", rotor lag {1e3 * motor_lag_s:g} ms"
    say(f"state: estimated (cable sensor: {cable_sensor}, inputs "
        f"{', '.join(state.inputs)}; rotor speeds: {rotors})")  # fmt: skip
    return state
