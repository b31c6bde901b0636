"""ArduPilot at the edges: what differs from PX4 for a companion sending SET_ATTITUDE_TARGET.

Checked against ArduPilot's own code (ArduCopter ``GCS_MAVLink_Copter.cpp``,
``handle_message_set_attitude_target``; ``mode.h`` numbering; ``AP_Param``'s PARAM_VALUE),
read with the project's search tool, not against a running ArduPilot:

- **Modes**: the rates setpoint is accepted in GUIDED (custom mode 4) and GUIDED_NOGPS (20)
  of ArduCopter; PX4's OFFBOARD is main mode 6 in ``custom_mode >> 16``.
- **Thrust**: ArduCopter reads ``thrust`` as a climb rate (0.5 = hold altitude, scaled by the
  waypoint speeds) unless ``GUID_OPTIONS`` bit 3 (8, "SetAttitudeTarget interprets Thrust As
  Thrust") is set; then as thrust in -1 .. 1. It also wants all three body rates or none.
- **Parameters**: ArduPilot sends integer parameters as the float of their value
  (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``), PX4 byte-wise.

The rates design models PX4's rate loop, not ArduPilot's (``ATC_RAT_*``), so
``fly --output rates`` refuses an ArduPilot vehicle with one line (:func:`check_rates_autopilot`)
instead of flying it on the wrong model.
"""

from __future__ import annotations

from typing import Any

from quadpayload.bridge.flight.config import FlightError

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
#: ArduCopter custom modes that take SET_ATTITUDE_TARGET.
COPTER_MODE_GUIDED = 4
COPTER_MODE_GUIDED_NOGPS = 20
#: GUID_OPTIONS bit: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate.
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3
_INTEGER_TYPES = (1, 2, 3, 4, 5, 6, 7, 8)  # MAV_PARAM_TYPE UINT8 .. INT64

REFUSAL = (
    "ArduPilot vehicle: --output rates is refused: its GUIDED_NOGPS (custom mode "
    f"{COPTER_MODE_GUIDED_NOGPS}) reads SET_ATTITUDE_TARGET thrust as a climb rate unless "
    "GUID_OPTIONS bit 3 is set, its integer parameters arrive float-cast, and its rate loop "
    "(ATC_RAT_*) is not the PX4 loop the rates design models; use a PX4 vehicle"
)


def is_ardupilot(heartbeat: Any) -> bool:
    """Whether a HEARTBEAT comes from ArduPilot."""
    return int(heartbeat.autopilot) == MAV_AUTOPILOT_ARDUPILOTMEGA


def decode_param_value_c_cast(msg: Any) -> float | int:
    """A PARAM_VALUE's value as ArduPilot encodes it: integers as the float of their value."""
    value = float(msg.param_value)
    if int(msg.param_type) in _INTEGER_TYPES:
        return int(round(value))
    return value


def thrust_is_thrust(guid_options: int) -> bool:
    """Whether ArduCopter (with this GUID_OPTIONS) reads SET_ATTITUDE_TARGET thrust as thrust."""
    return bool(int(guid_options) & GUID_OPTIONS_THRUST_AS_THRUST)


def check_rates_autopilot(heartbeat: Any) -> None:
    """Refuse (:class:`FlightError`, one line) a vehicle the rates design does not model."""
    if is_ardupilot(heartbeat):
        raise FlightError(REFUSAL)
