"""PX4's px4_msgs types for uXRCE-DDS, field for field as the ``.msg`` files of v1.15.4 and v1.16.2.

Each struct is a :class:`cyclonedds.idl.IdlStruct` in the order of its ``.msg`` file, with
the units in the comments; constants are class attributes (not fields). Only VehicleStatus
and VehicleLocalPosition differ between the two releases among the messages used here
(``*V115`` are the v1.15 ones). Topics, QoS and the participant are in
:mod:`quadpayload.sim.wire.dds`.
"""

# No "from __future__ import annotations": cyclonedds resolves the field types at class creation.

import math
from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as t

_PREFIX = "px4_msgs::msg::dds_::"


def _nan(n: int) -> list[float]:
    return [math.nan] * n


def _zeros(n: int) -> list[float]:
    return [0.0] * n


# ============================================================================ /fmu/in
@dataclass
class OffboardControlMode(IdlStruct, typename=_PREFIX + "OffboardControlMode_"):
    """Which offboard setpoints the companion streams; PX4 needs it at more than 2 Hz."""

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    position: bool = False
    velocity: bool = False
    acceleration: bool = False
    attitude: bool = False
    body_rate: bool = False
    thrust_and_torque: bool = False
    direct_actuator: bool = False


@dataclass
class ActuatorMotors(IdlStruct, typename=_PREFIX + "ActuatorMotors_"):
    """Motor control: normalized thrust per motor (PX4 motor order), bypassing allocation."""

    MESSAGE_VERSION = 0  # v1.16
    ACTUATOR_FUNCTION_MOTOR1 = 101
    NUM_CONTROLS = 12

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    # the timestamp the data this control response is based on was sampled (microseconds)
    timestamp_sample: t.uint64 = 0
    reversible_flags: t.uint16 = 0  # bitset which motors are configured to be reversible
    # range [-1, 1], 1 maximum positive thrust, -1 maximum negative (if not supported by the
    # output, < 0 maps to NaN); NaN maps to disarmed (stop the motors)
    control: t.array[t.float32, 12] = field(default_factory=lambda: _nan(12))


@dataclass
class VehicleThrustSetpoint(IdlStruct, typename=_PREFIX + "VehicleThrustSetpoint_"):
    """Collective thrust (normalized), body FRD; with thrust_and_torque, PX4 allocates it."""

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    timestamp_sample: t.uint64 = 0  # timestamp of the data sample it is based on (us)
    xyz: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))  # [-1, 1]


@dataclass
class VehicleTorqueSetpoint(IdlStruct, typename=_PREFIX + "VehicleTorqueSetpoint_"):
    """Torque about the body FRD axes (normalized)."""

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    timestamp_sample: t.uint64 = 0  # timestamp of the data sample it is based on (us)
    xyz: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))  # normalized


@dataclass
class VehicleCommand(IdlStruct, typename=_PREFIX + "VehicleCommand_"):
    """A MAVLink-style command (MAV_CMD numbering); PX4 answers with VehicleCommandAck."""

    MESSAGE_VERSION = 0  # v1.16
    VEHICLE_CMD_NAV_LOITER_UNLIM = 17
    VEHICLE_CMD_NAV_LAND = 21
    VEHICLE_CMD_NAV_TAKEOFF = 22
    VEHICLE_CMD_DO_SET_MODE = 176  # param1 base mode (1: custom), param2 main, param3 sub
    VEHICLE_CMD_COMPONENT_ARM_DISARM = 400  # param1 1 arm / 0 disarm, param2 21196 force
    ARMING_ACTION_DISARM = 0
    ARMING_ACTION_ARM = 1

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    param1: t.float32 = 0.0  # Parameter 1, as defined by MAVLink uint16 VEHICLE_CMD enum
    param2: t.float32 = 0.0
    param3: t.float32 = 0.0
    param4: t.float32 = 0.0
    param5: t.float64 = 0.0
    param6: t.float64 = 0.0
    param7: t.float32 = 0.0
    command: t.uint32 = 0  # Command ID
    target_system: t.uint8 = 0  # System which should execute the command
    target_component: t.uint8 = 0  # Component which should execute it, 0 for all
    source_system: t.uint8 = 0  # System sending the command
    source_component: t.uint16 = 0  # Component / mode executor sending the command
    confirmation: t.uint8 = 0  # 0: first transmission; 1-255: confirmation transmissions
    from_external: bool = False


# =========================================================================== /fmu/out
@dataclass
class VehicleCommandAck(IdlStruct, typename=_PREFIX + "VehicleCommandAck_"):
    """Acknowledgement of a VehicleCommand (MAV_RESULT numbering)."""

    MESSAGE_VERSION = 0  # v1.16
    VEHICLE_CMD_RESULT_ACCEPTED = 0
    VEHICLE_CMD_RESULT_TEMPORARILY_REJECTED = 1
    VEHICLE_CMD_RESULT_DENIED = 2
    VEHICLE_CMD_RESULT_UNSUPPORTED = 3
    VEHICLE_CMD_RESULT_FAILED = 4
    VEHICLE_CMD_RESULT_IN_PROGRESS = 5
    VEHICLE_CMD_RESULT_CANCELLED = 6

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    command: t.uint32 = 0  # Command that is being acknowledged
    result: t.uint8 = 0  # Command result
    result_param1: t.uint8 = 0  # denial reason, or progress [%] when IN_PROGRESS
    result_param2: t.int32 = 0  # Additional parameter of the result
    target_system: t.uint8 = 0
    target_component: t.uint16 = 0  # Target component / mode executor
    from_external: bool = False  # Indicates if the command came from an external source


@dataclass
class VehicleOdometry(IdlStruct, typename=_PREFIX + "VehicleOdometry_"):
    """The estimator's odometry (REP 147): pose in NED, velocity in NED, rates in FRD."""

    MESSAGE_VERSION = 0  # v1.16
    POSE_FRAME_UNKNOWN = 0
    POSE_FRAME_NED = 1
    POSE_FRAME_FRD = 2
    VELOCITY_FRAME_UNKNOWN = 0
    VELOCITY_FRAME_NED = 1
    VELOCITY_FRAME_FRD = 2
    VELOCITY_FRAME_BODY_FRD = 3

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    timestamp_sample: t.uint64 = 0  # (microseconds)
    pose_frame: t.uint8 = 0  # Position and orientation frame of reference
    # Position in meters, frame pose_frame. NaN if invalid/unknown
    position: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    # Quaternion rotation from FRD body frame to reference frame. First value NaN if invalid
    q: t.array[t.float32, 4] = field(default_factory=lambda: _nan(4))
    velocity_frame: t.uint8 = 0  # Reference frame of the velocity data
    # Velocity in meters/sec, frame velocity_frame. NaN if invalid/unknown
    velocity: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    # Angular velocity in body-fixed frame (rad/s). NaN if invalid/unknown
    angular_velocity: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    position_variance: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))  # m^2
    orientation_variance: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    velocity_variance: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    reset_counter: t.uint8 = 0
    quality: t.int8 = 0


@dataclass
class VehicleAttitude(IdlStruct, typename=_PREFIX + "VehicleAttitude_"):
    """Attitude quaternion (Hamilton, w x y z) from body FRD to NED."""

    MESSAGE_VERSION = 0  # v1.16

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    timestamp_sample: t.uint64 = 0  # the timestamp of the raw data (microseconds)
    q: t.array[t.float32, 4] = field(default_factory=lambda: _nan(4))
    # Amount by which quaternion has changed during last reset
    delta_q_reset: t.array[t.float32, 4] = field(default_factory=lambda: _zeros(4))
    quat_reset_counter: t.uint8 = 0  # Quaternion reset counter


@dataclass
class SensorCombined(IdlStruct, typename=_PREFIX + "SensorCombined_"):
    """IMU readings in SI units, body FRD (gyro sample time = timestamp)."""

    RELATIVE_TIMESTAMP_INVALID = 2147483647
    CLIPPING_X = 1
    CLIPPING_Y = 2
    CLIPPING_Z = 4

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    gyro_rad: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))  # rad/s
    gyro_integral_dt: t.uint32 = 0  # gyro sampling period (microseconds)
    # timestamp + accelerometer_timestamp_relative = accelerometer timestamp (microseconds)
    accelerometer_timestamp_relative: t.int32 = 0
    accelerometer_m_s2: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))  # m/s^2
    accelerometer_integral_dt: t.uint32 = 0  # accelerometer sampling period (microseconds)
    accelerometer_clipping: t.uint8 = 0  # per-axis clipping bitfield
    gyro_clipping: t.uint8 = 0  # per-axis clipping bitfield
    accel_calibration_count: t.uint8 = 0  # calibration changed counter
    gyro_calibration_count: t.uint8 = 0  # calibration changed counter


@dataclass
class EscReport(IdlStruct, typename=_PREFIX + "EscReport_"):
    """One ESC's telemetry (nested in EscStatus)."""

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    esc_errorcount: t.uint32 = 0  # Number of reported errors by ESC - if supported
    esc_rpm: t.int32 = 0  # Motor RPM, negative for reverse rotation [RPM] - if supported
    esc_voltage: t.float32 = 0.0  # [V] - if supported
    esc_current: t.float32 = 0.0  # [A] - if supported
    esc_temperature: t.float32 = 0.0  # [degC] - if supported
    esc_address: t.uint8 = 0  # Address of current ESC (in most cases 1-8)
    esc_cmdcount: t.uint8 = 0  # Counter of number of commands
    esc_state: t.uint8 = 0  # State of ESC - depend on Vendor
    actuator_function: t.uint8 = 0  # actuator output function (one of Motor1...MotorN)
    failures: t.uint16 = 0  # Bitmask to indicate the internal ESC faults
    esc_power: t.int8 = 0  # Applied power 0-100 in % (negative values reserved)


@dataclass
class EscStatus(IdlStruct, typename=_PREFIX + "EscStatus_"):
    """ESC telemetry of up to 8 ESCs (not in PX4's default dds_topics.yaml: add it)."""

    CONNECTED_ESC_MAX = 8
    ESC_CONNECTION_TYPE_PPM = 0
    ESC_CONNECTION_TYPE_SERIAL = 1
    ESC_CONNECTION_TYPE_ONESHOT = 2
    ESC_CONNECTION_TYPE_I2C = 3
    ESC_CONNECTION_TYPE_CAN = 4
    ESC_CONNECTION_TYPE_DSHOT = 5

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    counter: t.uint16 = 0  # incremented by the writing thread every time new data is stored
    esc_count: t.uint8 = 0  # number of connected ESCs
    esc_connectiontype: t.uint8 = 0  # how ESCs connected to the system
    esc_online_flags: t.uint8 = 0  # Bitmask indicating which ESC is online/offline
    esc_armed_flags: t.uint8 = 0  # Bitmask indicating which ESC is armed
    esc: t.array[EscReport, 8] = field(default_factory=lambda: [EscReport() for _ in range(8)])


class _VehicleStatusConstants:
    """VehicleStatus constants used here (the same in v1.15 and v1.16)."""

    ARMING_STATE_DISARMED = 1
    ARMING_STATE_ARMED = 2
    NAVIGATION_STATE_MANUAL = 0
    NAVIGATION_STATE_POSCTL = 2
    NAVIGATION_STATE_AUTO_LOITER = 4
    NAVIGATION_STATE_TERMINATION = 13
    NAVIGATION_STATE_OFFBOARD = 14
    NAVIGATION_STATE_AUTO_TAKEOFF = 17
    NAVIGATION_STATE_AUTO_LAND = 18
    VEHICLE_TYPE_ROTARY_WING = 1
    HIL_STATE_OFF = 0


@dataclass
class VehicleStatus(IdlStruct, typename=_PREFIX + "VehicleStatus_"):
    """Arming state, navigation state, failsafe (PX4 v1.16: MESSAGE_VERSION 1)."""

    MESSAGE_VERSION = 1

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    armed_time: t.uint64 = 0  # Arming timestamp (microseconds)
    takeoff_time: t.uint64 = 0  # Takeoff timestamp (microseconds)
    arming_state: t.uint8 = 0
    latest_arming_reason: t.uint8 = 0
    latest_disarming_reason: t.uint8 = 0
    nav_state_timestamp: t.uint64 = 0  # time when current nav_state activated (microseconds)
    nav_state_user_intention: t.uint8 = 0  # Mode that the user selected
    nav_state: t.uint8 = 0  # Currently active mode
    executor_in_charge: t.uint8 = 0  # Current mode executor in charge (0=Autopilot)
    valid_nav_states_mask: t.uint32 = 0  # Bitmask for all valid nav_state values
    can_set_nav_states_mask: t.uint32 = 0  # Bitmask for all modes that a user can select
    failure_detector_status: t.uint16 = 0
    hil_state: t.uint8 = 0
    vehicle_type: t.uint8 = 0
    failsafe: bool = False  # true if system is in failsafe state
    failsafe_and_user_took_over: bool = False
    failsafe_defer_state: t.uint8 = 0  # one of FAILSAFE_DEFER_STATE_*
    gcs_connection_lost: bool = False  # datalink to GCS lost
    gcs_connection_lost_counter: t.uint8 = 0  # counts unique GCS connection lost events
    high_latency_data_link_lost: bool = False
    is_vtol: bool = False
    is_vtol_tailsitter: bool = False
    in_transition_mode: bool = False
    in_transition_to_fw: bool = False
    system_type: t.uint8 = 0  # MAVLink MAV_TYPE
    system_id: t.uint8 = 0  # MAVLink system id
    component_id: t.uint8 = 0  # MAVLink component id
    safety_button_available: bool = False
    safety_off: bool = False
    power_input_valid: bool = False
    usb_connected: bool = False
    open_drone_id_system_present: bool = False
    open_drone_id_system_healthy: bool = False
    parachute_system_present: bool = False
    parachute_system_healthy: bool = False
    rc_calibration_in_progress: bool = False
    calibration_enabled: bool = False
    pre_flight_checks_pass: bool = False  # true if all checks necessary to arm pass


@dataclass
class VehicleStatusV115(IdlStruct, typename=_PREFIX + "VehicleStatus_"):
    """VehicleStatus of PX4 v1.15: as v1.16 plus the two avoidance fields it later dropped."""

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    armed_time: t.uint64 = 0  # Arming timestamp (microseconds)
    takeoff_time: t.uint64 = 0  # Takeoff timestamp (microseconds)
    arming_state: t.uint8 = 0
    latest_arming_reason: t.uint8 = 0
    latest_disarming_reason: t.uint8 = 0
    nav_state_timestamp: t.uint64 = 0  # time when current nav_state activated (microseconds)
    nav_state_user_intention: t.uint8 = 0
    nav_state: t.uint8 = 0
    executor_in_charge: t.uint8 = 0
    valid_nav_states_mask: t.uint32 = 0
    can_set_nav_states_mask: t.uint32 = 0
    failure_detector_status: t.uint16 = 0
    hil_state: t.uint8 = 0
    vehicle_type: t.uint8 = 0
    failsafe: bool = False
    failsafe_and_user_took_over: bool = False
    failsafe_defer_state: t.uint8 = 0
    gcs_connection_lost: bool = False
    gcs_connection_lost_counter: t.uint8 = 0
    high_latency_data_link_lost: bool = False
    is_vtol: bool = False
    is_vtol_tailsitter: bool = False
    in_transition_mode: bool = False
    in_transition_to_fw: bool = False
    system_type: t.uint8 = 0
    system_id: t.uint8 = 0
    component_id: t.uint8 = 0
    safety_button_available: bool = False
    safety_off: bool = False
    power_input_valid: bool = False
    usb_connected: bool = False
    open_drone_id_system_present: bool = False
    open_drone_id_system_healthy: bool = False
    parachute_system_present: bool = False
    parachute_system_healthy: bool = False
    avoidance_system_required: bool = False  # COM_OBS_AVOID (removed in v1.16)
    avoidance_system_valid: bool = False  # (removed in v1.16)
    rc_calibration_in_progress: bool = False
    calibration_enabled: bool = False
    pre_flight_checks_pass: bool = False


# The constants belong to both layouts (a mixin base would confuse Cyclone's type builder).
for _cls in (VehicleStatus, VehicleStatusV115):
    for _name, _value in vars(_VehicleStatusConstants).items():
        if _name.isupper():
            setattr(_cls, _name, _value)


@dataclass
class VehicleLocalPosition(IdlStruct, typename=_PREFIX + "VehicleLocalPosition_"):
    """The estimator's local position (NED, m) and velocity (m/s), PX4 v1.16 layout."""

    MESSAGE_VERSION = 0

    timestamp: t.uint64 = 0  # time since system start (microseconds)
    timestamp_sample: t.uint64 = 0  # the timestamp of the raw data (microseconds)
    xy_valid: bool = False  # true if x and y are valid
    z_valid: bool = False  # true if z is valid
    v_xy_valid: bool = False  # true if vx and vy are valid
    v_z_valid: bool = False  # true if vz is valid
    x: t.float32 = 0.0  # North position in NED earth-fixed frame, (metres)
    y: t.float32 = 0.0  # East position in NED earth-fixed frame, (metres)
    z: t.float32 = 0.0  # Down position (negative altitude) in NED earth-fixed frame, (metres)
    delta_xy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))  # reset shift, m
    xy_reset_counter: t.uint8 = 0
    delta_z: t.float32 = 0.0  # reset shift, m
    z_reset_counter: t.uint8 = 0
    vx: t.float32 = 0.0  # North velocity in NED earth-fixed frame, (metres/sec)
    vy: t.float32 = 0.0  # East velocity in NED earth-fixed frame, (metres/sec)
    vz: t.float32 = 0.0  # Down velocity in NED earth-fixed frame, (metres/sec)
    z_deriv: t.float32 = 0.0  # Down position time derivative in NED (metres/sec)
    delta_vxy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))  # m/s
    vxy_reset_counter: t.uint8 = 0
    delta_vz: t.float32 = 0.0  # m/s
    vz_reset_counter: t.uint8 = 0
    ax: t.float32 = 0.0  # North velocity derivative in NED earth-fixed frame, (metres/sec^2)
    ay: t.float32 = 0.0  # East velocity derivative in NED earth-fixed frame, (metres/sec^2)
    az: t.float32 = 0.0  # Down velocity derivative in NED earth-fixed frame, (metres/sec^2)
    heading: t.float32 = 0.0  # Euler yaw angle relative to NED, -PI..+PI, (radians)
    heading_var: t.float32 = 0.0  # rad^2
    unaided_heading: t.float32 = 0.0  # heading from integrating corrected gyro data only, rad
    delta_heading: t.float32 = 0.0  # Heading delta caused by latest heading reset [rad]
    heading_reset_counter: t.uint8 = 0
    heading_good_for_control: bool = False
    tilt_var: t.float32 = 0.0  # rad^2
    xy_global: bool = False  # true if position (x, y) has a valid global reference
    z_global: bool = False  # true if z has a valid global reference (ref_alt)
    ref_timestamp: t.uint64 = 0  # Time when reference position was set (microseconds)
    ref_lat: t.float64 = 0.0  # Reference point latitude, (degrees)
    ref_lon: t.float64 = 0.0  # Reference point longitude, (degrees)
    ref_alt: t.float32 = 0.0  # Reference altitude AMSL, (metres)
    dist_bottom_valid: bool = False  # true if distance to bottom surface is valid
    dist_bottom: t.float32 = 0.0  # Distance from bottom surface to ground, (metres)
    dist_bottom_var: t.float32 = 0.0  # terrain estimate variance (m^2)
    delta_dist_bottom: t.float32 = 0.0  # dist bottom shift in latest reset [m]
    dist_bottom_reset_counter: t.uint8 = 0
    dist_bottom_sensor_bitfield: t.uint8 = 0
    eph: t.float32 = 0.0  # Standard deviation of horizontal position error, (metres)
    epv: t.float32 = 0.0  # Standard deviation of vertical position error, (metres)
    evh: t.float32 = 0.0  # Standard deviation of horizontal velocity error, (metres/sec)
    evv: t.float32 = 0.0  # Standard deviation of vertical velocity error, (metres/sec)
    dead_reckoning: bool = False  # True if this position is estimated through dead-reckoning
    vxy_max: t.float32 = math.inf  # maximum horizontal speed (meters/sec)
    vz_max: t.float32 = math.inf  # maximum vertical speed (meters/sec)
    hagl_min: t.float32 = math.inf  # minimum height above ground level (meters)
    hagl_max_z: t.float32 = math.inf  # max height above ground for z-control (meters)
    hagl_max_xy: t.float32 = math.inf  # max height above ground for xy-control (meters)


@dataclass
class VehicleLocalPositionV115(IdlStruct, typename=_PREFIX + "VehicleLocalPosition_"):
    """VehicleLocalPosition of PX4 v1.15 (distance to bottom and limits laid out as then)."""

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    xy_valid: bool = False
    z_valid: bool = False
    v_xy_valid: bool = False
    v_z_valid: bool = False
    x: t.float32 = 0.0  # m, NED
    y: t.float32 = 0.0  # m, NED
    z: t.float32 = 0.0  # m, NED
    delta_xy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))
    xy_reset_counter: t.uint8 = 0
    delta_z: t.float32 = 0.0
    z_reset_counter: t.uint8 = 0
    vx: t.float32 = 0.0  # m/s, NED
    vy: t.float32 = 0.0  # m/s, NED
    vz: t.float32 = 0.0  # m/s, NED
    z_deriv: t.float32 = 0.0
    delta_vxy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))
    vxy_reset_counter: t.uint8 = 0
    delta_vz: t.float32 = 0.0
    vz_reset_counter: t.uint8 = 0
    ax: t.float32 = 0.0  # m/s^2, NED
    ay: t.float32 = 0.0
    az: t.float32 = 0.0
    heading: t.float32 = 0.0  # rad
    heading_var: t.float32 = 0.0
    unaided_heading: t.float32 = 0.0
    delta_heading: t.float32 = 0.0
    heading_reset_counter: t.uint8 = 0
    heading_good_for_control: bool = False
    tilt_var: t.float32 = 0.0
    xy_global: bool = False
    z_global: bool = False
    ref_timestamp: t.uint64 = 0
    ref_lat: t.float64 = 0.0  # deg
    ref_lon: t.float64 = 0.0  # deg
    ref_alt: t.float32 = 0.0  # m AMSL
    dist_bottom: t.float32 = 0.0  # m
    dist_bottom_valid: bool = False
    dist_bottom_sensor_bitfield: t.uint8 = 0
    eph: t.float32 = 0.0
    epv: t.float32 = 0.0
    evh: t.float32 = 0.0
    evv: t.float32 = 0.0
    dead_reckoning: bool = False
    vxy_max: t.float32 = 0.0  # 0 when limiting not required (m/s)
    vz_max: t.float32 = 0.0  # 0 when limiting not required (m/s)
    hagl_min: t.float32 = 0.0  # 0 when limiting not required (m)
    hagl_max: t.float32 = 0.0  # 0 when limiting not required (m)
