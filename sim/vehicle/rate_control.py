"""PX4's multicopter rate controller and the body-rate setpoints of SET_ATTITUDE_TARGET.

The controller is PX4's ``RateControl`` (``src/lib/rate_control``) as ``mc_rate_control``
runs it, written again from its description, not copied:

- torque = P e + I_state - D a_f + FF w_sp, with e = w_sp - w (FRD body rates, rad/s), a_f
  the angular acceleration low-passed at ``IMU_DGYRO_CUTOFF``, and P, I, D the parameters
  times ``MC_*RATE_K`` (the ideal form's gain); the torque is normalized (the allocator's
  units, :mod:`sim.vehicle.allocation`);
- the integrator is updated after the output (first order, dt of the gyro samples,
  constrained to 0.125 .. 20 ms), scaled down for large errors by
  ``max(0, 1 - (e / 400 deg/s)^2)``, clamped to ``MC_*R_INT_LIM``, stopped on an axis while the
  allocator reports that axis saturated in the direction it would wind, frozen while landed
  and reset while disarmed;
- the yaw torque is low-passed at ``MC_YAW_TQ_CUTOFF`` (rotor acceleration makes yaw noisy);
- it runs once per gyro sample, ``IMU_GYRO_RATEMAX`` per second.

``MC_*RATE_MAX`` are the attitude controller's limits in PX4, not applied to offboard rate
setpoints (PX4 forwards those unclamped); they are served so a companion can read them, and
the bridge keeps its setpoints inside them.

SET_ATTITUDE_TARGET as PX4's ``mavlink_receiver`` reads it: with ``ATTITUDE_IGNORE`` (128)
set and neither roll- nor pitch-rate ignored, the message is a body-rate setpoint (FRD,
rad/s); a yaw rate flagged ignored holds the current yaw rate; ``thrust`` (0..1) becomes the
collective thrust ``thrust_body = (0, 0, -thrust)`` (the message's own ``thrust_body``
field and its ``THRUST_BODY_SET`` bit (32) are read by PX4 for attitude setpoints only, and
ignored here as there). Every accepted message is an offboard
signal (it keeps OFFBOARD available and resets the loss timer); it drives the rotors only in
OFFBOARD. Refused here (counted, never applied, one STATUSTEXT a second): attitude
setpoints (this vehicle has no attitude controller), ``THROTTLE_IGNORE`` (PX4 would hold
zero thrust), a non-finite value, a thrust outside [0, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadpayload.firmware_params import RateLoopParams
from quadpayload.sim.plant.state import (
    DPHI,
    DPSI,
    DTHETA,
    PHI,
    THETA,
    euler_rate_matrix,
    flu_to_frd,
)

#: type_mask bits of SET_ATTITUDE_TARGET (MAVLink ATTITUDE_TARGET_TYPEMASK).
ROLL_RATE_IGNORE = 1
PITCH_RATE_IGNORE = 2
YAW_RATE_IGNORE = 4
THRUST_BODY_SET = 32
THROTTLE_IGNORE = 64
ATTITUDE_IGNORE = 128
#: The integrator's gain falls with the rate error relative to this (PX4: 400 deg/s).
I_FACTOR_RATE_RAD_S = math.radians(400.0)
#: PX4 bounds the controller's dt to this range, s.
DT_MIN_S, DT_MAX_S = 0.000125, 0.02


class RateSetpointError(ValueError):
    """A SET_ATTITUDE_TARGET the vehicle refuses; the message says why."""


def alpha_filter_coefficient(dt_s: float, cutoff_hz: float) -> float:
    """PX4's AlphaFilter: y += alpha (x - y) with alpha = dt / (dt + 1 / (2 pi fc)); 1 if off."""
    if cutoff_hz <= 0.0:
        return 1.0
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


class RateController:
    """PX4's rate PID with feed-forward (see the module docstring); holds the loop's state."""

    def __init__(self, params: RateLoopParams) -> None:
        self.params = params
        self._gains = np.array(
            [params.gain_p, params.gain_i, params.gain_d, params.ff, params.int_lim]
        )
        self.integral = np.zeros(3)
        self.accel_filtered = np.zeros(3)
        #: [yaw torque filter state]
        self._yaw = np.zeros(1)
        self._sat_pos = np.zeros(3, dtype=np.bool_)
        self._sat_neg = np.zeros(3, dtype=np.bool_)

    @property
    def yaw_torque(self) -> float:
        """The low-passed yaw torque (normalized)."""
        return float(self._yaw[0])

    def reset(self) -> None:
        """Integrator and filters to zero (disarmed, or a new offboard session)."""
        self.integral = np.zeros(3)
        self.accel_filtered = np.zeros(3)
        self._yaw = np.zeros(1)
        self._sat_pos[:] = False
        self._sat_neg[:] = False

    def set_saturation(self, positive: np.ndarray, negative: np.ndarray) -> None:
        """The allocator's saturation per axis (from the last allocation)."""
        self._sat_pos = np.asarray(positive, dtype=np.bool_).copy()
        self._sat_neg = np.asarray(negative, dtype=np.bool_).copy()

    def update(
        self,
        rate: np.ndarray,
        rate_sp: np.ndarray,
        accel: np.ndarray,
        dt_s: float,
        landed: bool = False,
    ) -> np.ndarray:
        """Normalized torque (FRD, 3) for measured rates, setpoints (NaN: hold the measured
        rate) and the raw angular acceleration, all FRD."""
        dt = min(max(float(dt_s), DT_MIN_S), DT_MAX_S)
        a_d = alpha_filter_coefficient(dt, self.params.dgyro_cutoff_hz)
        a_y = alpha_filter_coefficient(dt, self.params.yaw_torque_cutoff_hz)
        return _rate_pid(
            self._gains,
            self.integral,
            self.accel_filtered,
            self._yaw,
            self._sat_pos,
            self._sat_neg,
            np.ascontiguousarray(rate, dtype=float),
            np.ascontiguousarray(rate_sp, dtype=float),
            np.ascontiguousarray(accel, dtype=float),
            dt,
            a_d,
            a_y,
            bool(landed),
        )


# At the gyro rate inside the vehicle's loop: compiled, microseconds per sample.
@numba.njit(cache=True, nogil=True)
def _rate_pid(gains, integral, accel_f, yaw, sat_pos, sat_neg, rate, sp_in, accel, dt, a_d, a_y,
              landed):  # fmt: skip
    """One update of PX4's rate PID (in place on integral, accel_f, yaw); returns torque."""
    torque = np.empty(3)
    for i in range(3):
        sp = sp_in[i] if math.isfinite(sp_in[i]) else rate[i]
        accel_f[i] += a_d * (accel[i] - accel_f[i])
        e = sp - rate[i]
        torque[i] = gains[0, i] * e + integral[i] - gains[2, i] * accel_f[i] + gains[3, i] * sp
        if not landed:
            if sat_pos[i]:
                e = min(e, 0.0)
            if sat_neg[i]:
                e = max(e, 0.0)
            factor = max(0.0, 1.0 - (e / I_FACTOR_RATE_RAD_S) ** 2)
            new = integral[i] + factor * gains[1, i] * e * dt
            if math.isfinite(new):
                integral[i] = min(max(new, -gains[4, i]), gains[4, i])
    yaw[0] += a_y * (torque[2] - yaw[0])
    torque[2] = yaw[0]
    return torque


@dataclass(frozen=True)
class RatesSetpoint:
    """Body-rate setpoint (FRD, rad/s; NaN = hold the current rate) and collective thrust."""

    rates_frd_rad_s: tuple[float, float, float]
    thrust: float


def rates_setpoint(
    type_mask: int, body_rates_frd: tuple[float, float, float], thrust: float
) -> RatesSetpoint:
    """The setpoint a SET_ATTITUDE_TARGET asks for (PX4's reading, see the module docstring).

    Raises
    ------
    RateSetpointError
        For what this vehicle refuses (attitude setpoints, throttle ignored, non-finite or
        out-of-range values); the message is the STATUSTEXT.
    """
    mask = int(type_mask)
    if not mask & ATTITUDE_IGNORE:
        raise RateSetpointError(
            "Attitude setpoint refused: no attitude controller; set ATTITUDE_IGNORE for rates"
        )
    if mask & (ROLL_RATE_IGNORE | PITCH_RATE_IGNORE):
        raise RateSetpointError("Rate setpoint refused: roll and pitch rates are ignored")
    if mask & THROTTLE_IGNORE:
        raise RateSetpointError("Rate setpoint refused: thrust ignored (would be zero thrust)")
    rates = [float(v) for v in body_rates_frd]
    given = (0, 1) if mask & YAW_RATE_IGNORE else (0, 1, 2)
    if not all(math.isfinite(rates[i]) for i in given):
        raise RateSetpointError("Rate setpoint refused: non-finite body rate")
    if mask & YAW_RATE_IGNORE:
        rates[2] = math.nan
    thrust = float(thrust)
    if not (0.0 <= thrust <= 1.0):
        raise RateSetpointError("Rate setpoint refused: thrust non-finite or outside [0,1]")
    return RatesSetpoint((rates[0], rates[1], rates[2]), thrust)


def body_rates_and_accel_frd(
    x: np.ndarray, euler_accel: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Body angular rate and acceleration (FRD, rad/s and rad/s^2) from the paper state and
    the Euler-angle accelerations (phi'', theta'', psi'').

    FLU rates are ``W(phi, theta) eta'`` (eta = Z-Y-X Euler angles, paper frame); their time
    derivative is ``W eta'' + W' eta'``; FRD flips y and z.
    """
    phi, theta = x[PHI], x[THETA]
    d_eta = np.array([x[DPHI], x[DTHETA], x[DPSI]])
    dphi, dtheta = d_eta[0], d_eta[1]
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    W = euler_rate_matrix(phi, theta)
    # dW/dt = dW/dphi phi' + dW/dtheta theta'.
    dW = np.array([
        [0.0, 0.0, -ct * dtheta],
        [0.0, -sf * dphi, cf * ct * dphi - sf * st * dtheta],
        [0.0, -cf * dphi, -sf * ct * dphi - cf * st * dtheta],
    ])  # fmt: skip
    rates = W @ d_eta
    accel = W @ np.asarray(euler_accel, dtype=float) + dW @ d_eta
    return flu_to_frd(rates), flu_to_frd(accel)
