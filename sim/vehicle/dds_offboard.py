"""PX4's offboard rules for the DDS interface (pure logic, vehicle clock).

On PX4 the companion's OffboardControlMode stream is the offboard signal: OFFBOARD is
available while it arrives (> 2 Hz), and COM_OF_LOSS_T after the last one the commander
takes the COM_OBL_RC_ACT failsafe. Its flags say which setpoints the companion drives:
``direct_actuator`` hands ActuatorMotors straight to the outputs (the control allocator is
bypassed), ``thrust_and_torque`` feeds VehicleThrustSetpoint / VehicleTorqueSetpoint to the
allocator. Outside OFFBOARD, or without the flag, those setpoints are not used.

PX4 takes the first flag set in the order position, velocity, acceleration, attitude,
body_rate, thrust_and_torque, direct_actuator. This simulator flies the last two; an
OffboardControlMode whose first flag is one of the others is not counted as a signal (so
OFFBOARD stays unavailable, or is lost), and the vehicle says so once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpayload.sim.wire import dds as px4
from quadpayload.sim.wire.px4_thrust import signal_from_thrust

#: OffboardControlMode flags this simulator does not fly, in PX4's order of priority.
_OTHER_FLAGS = ("position", "velocity", "acceleration", "attitude", "body_rate")


@dataclass
class OffboardSignal:
    """The newest OffboardControlMode and when it arrived (vehicle time, s)."""

    last_s: float = -math.inf
    #: The control the newest OffboardControlMode selects: ``direct_actuator``,
    #: ``thrust_and_torque``, or None (a mode not simulated, or no flag).
    control: str | None = None
    unsupported_said: bool = False

    def take(self, msg: px4.OffboardControlMode, now_s: float) -> bool:
        """Record one OffboardControlMode; True if it counts as the offboard signal."""
        self.control = None
        if not any(getattr(msg, f) for f in _OTHER_FLAGS):
            if msg.thrust_and_torque:
                self.control = "thrust_and_torque"
            elif msg.direct_actuator:
                self.control = "direct_actuator"
        if self.control is None:
            return False
        self.last_s = now_s
        return True

    def asks_unsupported(self, msg: px4.OffboardControlMode) -> bool:
        """Whether ``msg`` selects a control this simulator does not fly."""
        return any(getattr(msg, f) for f in _OTHER_FLAGS)

    def enabled(self, control: str, now_s: float, loss_s: float) -> bool:
        """Setpoints of ``control`` are used: the newest mode selects it and is not older
        than ``loss_s`` (COM_OF_LOSS_T)."""
        return self.control == control and now_s - self.last_s <= loss_s


class ActuatorCommandError(ValueError):
    """An ActuatorMotors sample that is refused whole (a value beyond [-1, 1] or infinite)."""


def motor_signals(control: list[float], n_motors: int, thr_mdl_fac: float) -> np.ndarray:
    """ESC signals in [0, 1] (PX4 motor order) for ActuatorMotors ``control``.

    As PX4: NaN stops a motor, and a negative thrust on a motor that is not reversible is
    taken as NaN (stopped); the relative thrust goes through the thrust curve
    (THR_MDL_FAC). A value beyond [-1, 1] (or infinite) refuses the whole sample.
    """
    c = np.asarray(control[:n_motors], dtype=float)
    if c.shape != (n_motors,):
        raise ActuatorCommandError(f"ActuatorMotors carries {c.size} controls, need {n_motors}")
    finite = np.isfinite(c)
    if np.any(np.isinf(c)) or np.any(np.abs(c[finite]) > 1.0):
        raise ActuatorCommandError(f"ActuatorMotors control {c.tolist()} outside [-1, 1]")
    thrust = np.where(finite & (c > 0.0), c, 0.0)
    return signal_from_thrust(thrust, thr_mdl_fac)
