"""OFFBOARD with body-rate setpoints: the flight controller with PX4's rate loop behind it.

:class:`RatesFlightController` is :class:`~quadpayload.sim.vehicle.flight_controller.
FlightController` plus SET_ATTITUDE_TARGET (:mod:`quadpayload.sim.vehicle.rate_control`):

- an accepted rate setpoint is an offboard signal exactly as a motor command is (it counts
  towards PX4's "more than 2 Hz for 1 s" before OFFBOARD and resets the COM_OF_LOSS_T
  timer); in OFFBOARD the kind that came last flies: motor commands directly, rate
  setpoints through PX4's rate controller and allocator
  (:class:`~quadpayload.sim.vehicle.rate_loop.RateLoop`), which the runtime runs on the
  gyro schedule through :meth:`RatesFlightController.rates_chunk`;
- a refused one is counted (``refused_rate_setpoints``) and said once a second, never
  applied; one whose ``time_boot_ms`` is older than the sender's last is dropped as
  reordered (``stale_rate_setpoints``; equal ones are kept: the field has milliseconds, and
  a sender faster than real time sends several per millisecond);
- the rate loop starts afresh on entering OFFBOARD and when it takes over from motor
  commands, and is rebuilt when a rate-loop or airframe parameter changes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from quadpayload.firmware_params import Airframe, RateLoopParams
from quadpayload.sim.plant.state import Q_EULER_ANGLES
from quadpayload.sim.vehicle.flight_controller import (
    MAX_SOURCES,
    OFFBOARD_MIN_RATE_HZ,
    SENDER_RESTART_US,
    FlightController,
    Mode,
)
from quadpayload.sim.vehicle.rate_control import (
    RateSetpointError,
    RatesSetpoint,
    body_rates_and_accel_frd,
    rates_setpoint,
)
from quadpayload.sim.vehicle.rate_loop import RateLoop
from quadpayload.sim.wire.dialect import mavlink as mav


class RatesFlightController(FlightController):
    """The flight controller with SET_ATTITUDE_TARGET in OFFBOARD (module docstring)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: Which offboard command kind came last: "motors" or "rates".
        self.offboard_kind = "motors"
        self.rates_setpoint: RatesSetpoint | None = None
        self.refused_rate_setpoints = 0
        self.applied_rate_setpoints = 0
        self.stale_rate_setpoints = 0
        self._rates_last_us: dict[object, int] = {}
        self._rate_loop: RateLoop | None = None
        self._rate_loop_key: tuple = ()

    # ------------------------------------------------------------------ commands in
    def motor_command(self, controls: Any, now_s: float, time_usec: int = 0,
                      source: object = None, signal: bool = True) -> bool:  # fmt: skip
        before = (self.refused_motor_commands, self.stale_motor_commands)
        applied = super().motor_command(controls, now_s, time_usec, source, signal)
        if (self.refused_motor_commands, self.stale_motor_commands) == before:
            self.offboard_kind = "motors"
        return applied

    def rate_setpoint(
        self,
        type_mask: int,
        body_rates_frd: tuple[float, float, float],
        thrust: float,
        now_s: float,
        time_usec: int = 0,
        source: object = None,
    ) -> bool:
        """A SET_ATTITUDE_TARGET (PX4's reading); True if it drives the rotors now."""
        try:
            sp = rates_setpoint(type_mask, body_rates_frd, thrust)
        except (RateSetpointError, TypeError, ValueError) as exc:
            self.refused_rate_setpoints += 1
            if now_s - self._last_refusal_text_s >= 1.0:
                self._last_refusal_text_s = now_s
                text = str(exc) if isinstance(exc, RateSetpointError) else "malformed"
                self._say(mav.MAV_SEVERITY_WARNING, text)
            return False
        if self._reordered(time_usec, source):
            self.stale_rate_setpoints += 1
            return False
        # An offboard signal, as a motor command is (PX4's offboard condition counts it).
        if now_s - self.last_valid_s > 1.0 / OFFBOARD_MIN_RATE_HZ:
            self._streak_start_s = now_s
        self.last_valid_s = now_s
        if self.offboard_kind != "rates" and self._rate_loop is not None:
            self._rate_loop.reset()
        self.offboard_kind = "rates"
        self.rates_setpoint = sp
        applied = self.armed and self.mode is Mode.OFFBOARD and not self.terminated
        if applied:
            self.applied_rate_setpoints += 1
        return applied

    def rate_setpoint_message(self, msg: Any, now_s: float, source: object) -> bool:
        """A decoded SET_ATTITUDE_TARGET; True (a command step) unless it was reordered."""
        stale = self.stale_rate_setpoints
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        self.rate_setpoint(msg.type_mask, rates, msg.thrust, now_s,
                           int(msg.time_boot_ms) * 1000, source)  # fmt: skip
        return self.stale_rate_setpoints == stale

    def _reordered(self, time_usec: int, source: object) -> bool:
        if not time_usec:
            return False
        last = self._rates_last_us.get(source)
        if last is not None and time_usec < last and last - time_usec < SENDER_RESTART_US:
            return True
        if source not in self._rates_last_us and len(self._rates_last_us) >= MAX_SOURCES:
            self._rates_last_us.pop(next(iter(self._rates_last_us)))
        self._rates_last_us[source] = time_usec
        return False

    def set_mode(self, mode: Mode, x: np.ndarray, now_s: float) -> int:
        entering = mode is Mode.OFFBOARD and self.mode is not Mode.OFFBOARD
        result = super().set_mode(mode, x, now_s)
        if entering and self.mode is Mode.OFFBOARD and self._rate_loop is not None:
            self._rate_loop.reset()  # PX4 starts the rate integrators afresh here too
        return result

    # ------------------------------------------------------------------ the rate loop
    @property
    def rates_active(self) -> bool:
        """OFFBOARD flown by the rate loop (armed, not terminated, rate setpoints last)."""
        return (
            self.mode is Mode.OFFBOARD
            and self.offboard_kind == "rates"
            and self.armed
            and not self.terminated
            and self.rates_setpoint is not None
        )

    @property
    def rate_loop(self) -> RateLoop:
        """PX4's rate controller and allocator for the current parameters."""
        key = (id(self.params), self.omega_max)
        if self._rate_loop is None or key != self._rate_loop_key:
            airframe = Airframe.from_params(self.params)
            params = RateLoopParams.from_params(self.params)
            old = self._rate_loop
            if old is None or (airframe, params) != (old.airframe, old.params):
                self._rate_loop = RateLoop(airframe, params)
            self._rate_loop_key = key
        return self._rate_loop

    def rate_loop_step(self, now_s: float, x: np.ndarray, euler_accel: np.ndarray) -> np.ndarray:
        """One gyro sample: rotor speeds (rad/s, model order) until the next (ideal gyro)."""
        loop = self.rate_loop
        if self.rates_setpoint is None:
            return loop.omega_model_rad_s
        rates, accel = body_rates_and_accel_frd(x, euler_accel)
        return loop.step(now_s, rates, accel, self.rates_setpoint, landed=self.on_ground)

    def rates_chunk(
        self, now_s: float, dt_s: float, max_ticks: int, x: np.ndarray,
        accelerations: Callable[[], np.ndarray],
    ) -> tuple[int, np.ndarray | None]:  # fmt: skip
        """Physics steps to take before the next gyro sample (at most ``max_ticks``), and the
        new rotor command if a sample is due now (else None). ``accelerations()`` gives q''."""
        loop = self.rate_loop
        ticks = min(max_ticks, loop.ticks_to_next(now_s, dt_s))
        if not loop.due(now_s):
            return ticks, None
        return ticks, self.rate_loop_step(now_s, x, accelerations()[Q_EULER_ANGLES])

    def rotor_command(self, x: np.ndarray, dt_s: float, contact: Any = None) -> np.ndarray:
        if self.rates_active:
            return self.rate_loop.omega_model_rad_s.copy()
        return super().rotor_command(x, dt_s, contact)
