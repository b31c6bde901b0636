"""px4_msgs types for the tests, built from the text of PX4's ``.msg`` files.

Declared here independently of :mod:`sim.wire.dds` (the field lines below are PX4/px4_msgs
v1.15.4's, constants left out): a test that talks to the vehicle with these types checks
that the vehicle's own declarations match PX4's, field for field, on the wire.
"""

from __future__ import annotations

import itertools
import os
import re

from cyclonedds.idl import IdlStruct, make_idl_struct
from cyclonedds.idl import types as t

MSG_TEXT = {
    "OffboardControlMode": """
        uint64 timestamp
        bool position
        bool velocity
        bool acceleration
        bool attitude
        bool body_rate
        bool thrust_and_torque
        bool direct_actuator
    """,
    "ActuatorMotors": """
        uint64 timestamp
        uint64 timestamp_sample
        uint16 reversible_flags
        float32[12] control
    """,
    "VehicleCommand": """
        uint64 timestamp
        float32 param1
        float32 param2
        float32 param3
        float32 param4
        float64 param5
        float64 param6
        float32 param7
        uint32 command
        uint8 target_system
        uint8 target_component
        uint8 source_system
        uint16 source_component
        uint8 confirmation
        bool from_external
    """,
    "VehicleCommandAck": """
        uint64 timestamp
        uint32 command
        uint8 result
        uint8 result_param1
        int32 result_param2
        uint8 target_system
        uint16 target_component
        bool from_external
    """,
    "SensorCombined": """
        uint64 timestamp
        float32[3] gyro_rad
        uint32 gyro_integral_dt
        int32 accelerometer_timestamp_relative
        float32[3] accelerometer_m_s2
        uint32 accelerometer_integral_dt
        uint8 accelerometer_clipping
        uint8 gyro_clipping
        uint8 accel_calibration_count
        uint8 gyro_calibration_count
    """,
    "VehicleOdometry": """
        uint64 timestamp
        uint64 timestamp_sample
        uint8 pose_frame
        float32[3] position
        float32[4] q
        uint8 velocity_frame
        float32[3] velocity
        float32[3] angular_velocity
        float32[3] position_variance
        float32[3] orientation_variance
        float32[3] velocity_variance
        uint8 reset_counter
        int8 quality
    """,
    "VehicleStatus": """
        uint64 timestamp
        uint64 armed_time
        uint64 takeoff_time
        uint8 arming_state
        uint8 latest_arming_reason
        uint8 latest_disarming_reason
        uint64 nav_state_timestamp
        uint8 nav_state_user_intention
        uint8 nav_state
        uint8 executor_in_charge
        uint32 valid_nav_states_mask
        uint32 can_set_nav_states_mask
        uint16 failure_detector_status
        uint8 hil_state
        uint8 vehicle_type
        bool failsafe
        bool failsafe_and_user_took_over
        uint8 failsafe_defer_state
        bool gcs_connection_lost
        uint8 gcs_connection_lost_counter
        bool high_latency_data_link_lost
        bool is_vtol
        bool is_vtol_tailsitter
        bool in_transition_mode
        bool in_transition_to_fw
        uint8 system_type
        uint8 system_id
        uint8 component_id
        bool safety_button_available
        bool safety_off
        bool power_input_valid
        bool usb_connected
        bool open_drone_id_system_present
        bool open_drone_id_system_healthy
        bool parachute_system_present
        bool parachute_system_healthy
        bool avoidance_system_required
        bool avoidance_system_valid
        bool rc_calibration_in_progress
        bool calibration_enabled
        bool pre_flight_checks_pass
    """,
}

#: DDS domains for the tests of one process: 16 per process, all below 100 (Cyclone DDS's ports
#: are 7400 + 250 * domain + ..., so these stay below the ephemeral range free ports come from).
_DOMAINS = itertools.count(1 + (os.getpid() % 6) * 16)


def next_domain() -> int:
    """A DDS domain no other test of this process uses."""
    domain = next(_DOMAINS)
    assert domain < 100, "more DDS tests than domains set aside"
    return domain


_SCALARS = {
    "bool": bool, "uint8": t.uint8, "int8": t.int8, "uint16": t.uint16, "int16": t.int16,
    "uint32": t.uint32, "int32": t.int32, "uint64": t.uint64, "int64": t.int64,
    "float32": t.float32, "float64": t.float64,
}  # fmt: skip


def _fields(text: str) -> dict[str, object]:
    fields: dict[str, object] = {}
    for line in text.strip().splitlines():
        kind, name = line.split()
        m = re.fullmatch(r"(\w+)\[(\d+)\]", kind)
        fields[name] = t.array[_SCALARS[m[1]], int(m[2])] if m else _SCALARS[kind]
    return fields


#: v1.16.2's VehicleStatus (MESSAGE_VERSION 1): v1.15's without the two avoidance fields.
MSG_TEXT["VehicleStatusV116"] = "\n".join(
    line for line in MSG_TEXT["VehicleStatus"].splitlines() if "avoidance_system" not in line
)


def msg_type(name: str) -> type[IdlStruct]:
    """The IdlStruct for PX4 message ``name`` (``<Name>V116``: v1.16's layout), DDS type
    ``px4_msgs::msg::dds_::<Name>_``."""
    base = name.removesuffix("V116")
    return make_idl_struct(name, f"px4_msgs::msg::dds_::{base}_", _fields(MSG_TEXT[name]))


def build(cls: type[IdlStruct], **values: object) -> IdlStruct:
    """An instance with every field not given at zero (arrays of zeros)."""
    for line in MSG_TEXT[cls.__name__].strip().splitlines():
        kind, name = line.split()
        if name in values:
            continue
        m = re.fullmatch(r"(\w+)\[(\d+)\]", kind)
        base = m[1] if m else kind
        zero = False if base == "bool" else 0.0 if base.startswith("float") else 0
        values[name] = [zero] * int(m[2]) if m else zero
    return cls(**values)
