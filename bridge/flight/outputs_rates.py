"""Body-rate and thrust setpoints as SET_ATTITUDE_TARGET (PX4 OFFBOARD, rates mode).

:class:`MavlinkRatesOutput` has the motor sinks' ``send``/``close`` interface, with a command
``[p, q, r, T]``: body rates in FRD (rad/s) and the normalized collective thrust in [0, 1].
It sends ``type_mask = ATTITUDE_IGNORE`` (128): PX4's ``mavlink_receiver`` then takes the
message as a body-rate setpoint with ``thrust_body = (0, 0, -T)``, tracked by its rate
controller and allocator. A command with a non-finite value, a thrust outside [0, 1] or a
rate beyond the limit given is refused whole, before anything is sent.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from quadpayload.bridge.flight.outputs import MotorCommandError

#: SET_ATTITUDE_TARGET type_mask for body rates + thrust (attitude ignored).
RATES_TYPE_MASK = 128
#: The quaternion field is ignored with that mask; identity keeps it well formed.
_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)


def check_rates_command(cmd: Sequence[float], rate_max_rad_s: Sequence[float]) -> np.ndarray:
    """Validate ``[p, q, r, T]``; return it as a float array.

    Raises
    ------
    MotorCommandError
        Wrong length, a non-finite value, |rate| beyond its limit, or T outside [0, 1].
    """
    v = np.asarray(cmd, dtype=float)
    if v.shape != (4,):
        raise MotorCommandError(f"a rates command needs 4 values [p, q, r, T], got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise MotorCommandError(f"rates command {v.tolist()} has a non-finite value; refused")
    if np.any(np.abs(v[:3]) > np.asarray(rate_max_rad_s, dtype=float) * (1 + 1e-9)):
        raise MotorCommandError(f"rates command {v.tolist()} exceeds the rate limits; refused")
    if not 0.0 <= v[3] <= 1.0:
        raise MotorCommandError(f"rates command thrust {v[3]:g} is outside [0, 1]; refused")
    return v


class MavlinkRatesOutput:
    """SET_ATTITUDE_TARGET with body rates (FRD) and collective thrust.

    Parameters
    ----------
    connection
        A pymavlink connection (signing, if any, set up on it).
    target_system, target_component
        The flight controller's ids.
    rate_max_rad_s
        Refuse rates beyond these (the vehicle's MC_*RATE_MAX), rad/s.
    clock_ms
        Source of ``time_boot_ms``; by default milliseconds since start.
    """

    def __init__(
        self,
        connection: Any,
        target_system: int = 1,
        target_component: int = 1,
        rate_max_rad_s: Sequence[float] = (math.inf, math.inf, math.inf),
        clock_ms: Any = None,
    ) -> None:
        self.connection = connection
        self.target_system = target_system
        self.target_component = target_component
        self.rate_max_rad_s = tuple(float(r) for r in rate_max_rad_s)
        t0 = time.monotonic()
        self._clock_ms = clock_ms or (lambda: int((time.monotonic() - t0) * 1e3))
        self.sent = 0

    def send(self, cmd: Sequence[float]) -> None:
        v = check_rates_command(cmd, self.rate_max_rad_s)
        self.connection.mav.set_attitude_target_send(
            int(self._clock_ms()) & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            RATES_TYPE_MASK,
            _IDENTITY_Q,
            float(v[0]),
            float(v[1]),
            float(v[2]),
            float(v[3]),
        )
        self.sent += 1

    def close(self) -> None:
        """Nothing to release: the connection belongs to the caller."""
