"""The vehicle's inner loop in OFFBOARD rates mode: PX4's rate controller and allocator.

:class:`RateLoop` runs :class:`~sim.vehicle.rate_control.RateController` and
:class:`~sim.vehicle.allocation.Allocator` once per gyro sample (``IMU_GYRO_RATEMAX``): body
rates and angular acceleration in (FRD, from the physics), rotor-speed commands out. The
allocator's saturation reaches the controller one sample later, as PX4's
``control_allocator_status`` does. The runtime asks :meth:`RateLoop.ticks_to_next` how many
physics steps it may take before the next sample, so the loop's timing does not depend on how
the physics is chunked.
"""

from __future__ import annotations

import math

import numpy as np

from quadpayload.firmware_params import Airframe, RateLoopParams
from quadpayload.sim.vehicle.allocation import Allocation, Allocator
from quadpayload.sim.vehicle.rate_control import RateController, RatesSetpoint


class RateLoop:
    """PX4's rate controller + control allocator for one airframe (module docstring)."""

    def __init__(self, airframe: Airframe, params: RateLoopParams) -> None:
        self.airframe = airframe
        self.params = params
        self.controller = RateController(params)
        self.allocator = Allocator(airframe, params.thrust_model_factor)
        self.period_s = 1.0 / params.loop_rate_hz
        self.omega_max_rad_s = airframe.omega_max_rad_s
        self.model_order = list(airframe.model_order)
        self.omega_model_rad_s = np.zeros(4)
        self.last_allocation: Allocation | None = None
        self.samples = 0
        self.reset()

    def reset(self) -> None:
        """Integrator and filters to zero; the next sample is due at once."""
        self.controller.reset()
        self._next_s = -math.inf
        self._last_run_s: float | None = None

    def due(self, now_s: float) -> bool:
        return now_s >= self._next_s - 1e-9

    def ticks_to_next(self, now_s: float, dt_s: float) -> int:
        """Physics steps of ``dt_s`` until the next gyro sample (at least 1)."""
        if not math.isfinite(self._next_s):
            return 1
        return max(1, math.ceil((self._next_s - now_s) / dt_s - 1e-9))

    def step(
        self,
        now_s: float,
        rates_frd: np.ndarray,
        accel_frd: np.ndarray,
        setpoint: RatesSetpoint,
        landed: bool = False,
    ) -> np.ndarray:
        """One gyro sample: rotor-speed commands (rad/s, model rotor order)."""
        dt = self.period_s if self._last_run_s is None else now_s - self._last_run_s
        self._last_run_s = now_s
        self._next_s = (
            now_s + self.period_s
            if not math.isfinite(self._next_s)
            else (self._next_s + self.period_s)
        )
        if self._next_s <= now_s:  # fell behind (a stall): resume on the period from now
            self._next_s = now_s + self.period_s
        sp = np.array(setpoint.rates_frd_rad_s, dtype=float)
        torque = self.controller.update(rates_frd, sp, accel_frd, dt, landed)
        control = np.array([torque[0], torque[1], torque[2], 0.0, 0.0, -setpoint.thrust])
        alloc = self.allocator.allocate(control)
        self.controller.set_saturation(alloc.saturated_positive, alloc.saturated_negative)
        self.last_allocation = alloc
        self.omega_model_rad_s = alloc.outputs[self.model_order] * self.omega_max_rad_s
        self.samples += 1
        return self.omega_model_rad_s
