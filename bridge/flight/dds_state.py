"""The bridge's state over DDS: PX4's ``/fmu/out`` topics into the estimator's inputs.

With ``--transport dds --state-source estimate`` the state comes from what PX4's
uxrce_dds_client publishes, not from MAVLink:

- **VehicleOdometry** (EKF2's estimate): the quad's position and velocity, and its attitude
  with body rates; ``timestamp_sample`` is the reading's time. It is the tick: every control
  step answers one (VehicleLocalPosition and VehicleAttitude carry the same EKF2 estimate
  again; they are received and counted, not fused twice);
- **SensorCombined**: the accelerometer's specific force, at its own sample time;
- **EscStatus**: the ESCs' measured rpm per PX4 motor (``actuator_function``);
- **VehicleStatus**: mode (``nav_state``) and arming.

Each sample is handed to the flight as the MAVLink message PX4's mavlink module builds from
the same uORB topic (VehicleOdometry -> LOCAL_POSITION_NED + ATTITUDE, SensorCombined ->
HIGHRES_IMU, EscStatus -> ESC_STATUS, VehicleStatus -> HEARTBEAT), so one set of converters
(:mod:`.sensor_inputs`) and one flight loop serve both transports. MAVLink stays for what
PX4 serves only there (parameters, TIMESYNC, a ground station's heartbeat) and for the cable
encoder, a companion peripheral with its own input (``--cable-sensor``); the MAVLink copies
of the state's streams are turned off and ignored.

Time. PX4's client adds the offset of its session's time sync with the agent to every
``timestamp`` / ``timestamp_sample`` it writes (UXRCE_DDS_SYNCT, on by default): the stamps
arrive on the agent's clock, the companion's system time, and the offset between the two
clocks is zero by construction (no TIMESYNC needed). Without time sync (UXRCE_DDS_SYNCT = 0,
PX4's advice in simulation; the lockstep vehicle) they are PX4's boot time, the clock
MAVLink's TIMESYNC measures: the session's TIMESYNC offset then applies, as on the MAVLink
path. Which of the two is told by the stamps (:func:`stamps_are_unix_time`). Either way the
readings carry times relative to :attr:`DdsTimeBase.base_us` (float seconds keep
microseconds), and a lockstep vehicle, whose clock runs with neither, is followed by its
newest stamp (:class:`.state_estimate.VehicleClock`).
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from quadpayload.bridge.flight import connection as link
from quadpayload.bridge.flight.sensor_inputs import euler_from_quaternion
from quadpayload.sim.wire import dds as px4
from quadpayload.sim.wire.px4_modes import (
    PX4_MAIN_AUTO,
    PX4_MAIN_MANUAL,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_AUTO_LAND,
    PX4_SUB_AUTO_LOITER,
    PX4_SUB_AUTO_TAKEOFF,
)

log = logging.getLogger(__name__)

#: MAVLink streams whose content comes over DDS instead: turned off on the bridge's link and
#: ignored if they still arrive (a vehicle that does not honour SET_MESSAGE_INTERVAL).
REPLACED_STREAMS = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY",
                    "HIGHRES_IMU", "ESC_STATUS")  # fmt: skip
#: A stamp after 2001-09-09 (1e15 us of UNIX time) is on a calendar clock: PX4's client
#: synchronized it to the agent's system time. PX4's boot time never gets there (31 years).
UNIX_TIME_MIN_US = 10**15

_S = px4.VehicleStatus
#: PX4's nav_state -> (main, sub) custom mode, as PX4's mavlink module reports it
#: (get_px4_custom_mode); states the bridge never asks for map to their main mode.
_CUSTOM_MODE = {
    _S.NAVIGATION_STATE_MANUAL: (PX4_MAIN_MANUAL, 0),
    _S.NAVIGATION_STATE_OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
    _S.NAVIGATION_STATE_AUTO_LOITER: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    _S.NAVIGATION_STATE_AUTO_LAND: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
    _S.NAVIGATION_STATE_AUTO_TAKEOFF: (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF),
}
_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
_MAV_MODE_FLAG_SAFETY_ARMED = 128
#: SensorCombined's marker of an invalid sensor in a relative timestamp.
RELATIVE_TIMESTAMP_INVALID = 0x7FFFFFFF


class DdsView:
    """A DDS sample seen as a MAVLink message (``get_type``, source ids, the fields); also a
    MAVLink message moved onto the DDS stamps' clock."""

    def __init__(self, kind: str, system: int, component: int, **fields: Any) -> None:
        self._kind, self._system, self._component = kind, system, component
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self._kind

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._system

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self._component

    def __repr__(self) -> str:
        fields = {k: v for k, v in self.__dict__.items() if not k.startswith("_")}
        return f"DdsView({self._kind}, {fields})"


def stamps_are_unix_time(stamp_us: int) -> bool:
    """Whether a PX4 DDS stamp is on the agent's system clock (UXRCE_DDS_SYNCT on)."""
    return int(stamp_us) >= UNIX_TIME_MIN_US


@dataclass
class DdsTimeBase:
    """Where the DDS stamps are and what is subtracted from them, fixed at the first one.

    Attributes
    ----------
    synced
        True: the stamps are the companion's system time (PX4's client synced them); False:
        PX4's boot time; None: no stamp seen yet.
    base_us
        Subtracted from every stamp (the system time when the first one came; 0 for boot
        time): the readings' times are this many us later.
    """

    synced: bool | None = None
    base_us: int = 0
    system_clock_us: Callable[[], int] = field(default=lambda: time.time_ns() // 1000)

    def reading_us(self, stamp_us: int) -> int:
        """A stamp as the reading's time, us after :attr:`base_us`."""
        stamp_us = int(stamp_us)
        if self.synced is None:
            self.synced = stamps_are_unix_time(stamp_us)
            self.base_us = self.system_clock_us() if self.synced else 0
        return stamp_us - self.base_us

    def wire_us(self, t_s: float) -> int:
        """A reading time (s after the base) back as a stamp on the wire, us."""
        return int(round(t_s * 1e6)) + self.base_us

    def offset_s(self, monotonic: Callable[[], float] = time.monotonic) -> float:
        """Reading time minus the companion's monotonic clock (synced stamps only), s."""
        return (self.system_clock_us() - self.base_us) * 1e-6 - monotonic()


# ------------------------------------------------------------------ the conversions
def odometry_views(odom: Any, t_us: int, system: int, component: int) -> list[DdsView]:
    """VehicleOdometry -> LOCAL_POSITION_NED and ATTITUDE (PX4's EKF2 estimate), both at its
    ``timestamp_sample``; [] for a pose that is not NED (PX4's FRD "heading-free" frame)."""
    if int(odom.pose_frame) != px4.VehicleOdometry.POSE_FRAME_NED:
        return []
    roll, pitch, yaw = euler_from_quaternion(odom.q)
    vx, vy, vz = (float(v) for v in odom.velocity)
    frame = int(odom.velocity_frame)
    if frame == px4.VehicleOdometry.VELOCITY_FRAME_BODY_FRD:  # body -> NED
        vx, vy, vz = _body_to_ned(roll, pitch, yaw, (vx, vy, vz))
    elif frame != px4.VehicleOdometry.VELOCITY_FRAME_NED:
        vx = vy = vz = math.nan  # unknown, or FRD (heading-free): not usable
    x, y, z = (float(v) for v in odom.position)
    p, q, r = (float(v) for v in odom.angular_velocity)
    return [
        DdsView("LOCAL_POSITION_NED", system, component, time_usec=t_us, x=x, y=y, z=z,
                vx=vx, vy=vy, vz=vz),
        DdsView("ATTITUDE", system, component, time_usec=t_us, roll=roll, pitch=pitch,
                yaw=yaw, rollspeed=p, pitchspeed=q, yawspeed=r),
    ]  # fmt: skip


def _body_to_ned(roll: float, pitch: float, yaw: float, v: tuple) -> tuple[float, ...]:
    sr, cr, sp, cp = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch)
    sy, cy = math.sin(yaw), math.cos(yaw)
    rot = ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
           (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
           (-sp, cp * sr, cp * cr))  # fmt: skip
    return tuple(sum(rot[i][j] * v[j] for j in range(3)) for i in range(3))


def imu_view(sc: Any, t_us: int, system: int, component: int) -> DdsView:
    """SensorCombined -> HIGHRES_IMU (specific force and rates, FRD) at the accelerometer's
    sample time (``t_us`` is the gyro's, ``timestamp``)."""
    rel = int(sc.accelerometer_timestamp_relative)
    ax, ay, az = (float(v) for v in sc.accelerometer_m_s2)
    if rel == RELATIVE_TIMESTAMP_INVALID:  # PX4: the accelerometer values are invalid
        ax = ay = az = math.nan  # refused and counted by the estimator
        rel = 0
    t_acc = t_us + rel
    gx, gy, gz = (float(v) for v in sc.gyro_rad)
    return DdsView("HIGHRES_IMU", system, component, time_usec=t_acc, xacc=ax, yacc=ay,
                   zacc=az, xgyro=gx, ygyro=gy, zgyro=gz)  # fmt: skip


def esc_view(esc: Any, t_us: int, system: int, component: int) -> DdsView | None:
    """EscStatus -> ESC_STATUS: rpm per PX4 motor (ESC reports placed by their
    ``actuator_function``, Motor1 = 101); None without the four motors."""
    rpm: dict[int, int] = {}
    for i, report in enumerate(list(esc.esc)[: int(esc.esc_count)]):
        fn = int(report.actuator_function)
        motor = fn - px4.ActuatorMotors.ACTUATOR_FUNCTION_MOTOR1 if fn else i
        if 0 <= motor < 8:
            rpm[motor] = int(report.esc_rpm)
    if not all(m in rpm for m in range(4)):
        return None
    return DdsView("ESC_STATUS", system, component, time_usec=t_us,
                   rpm=[rpm[m] for m in range(max(rpm) + 1) if m in rpm])  # fmt: skip


def heartbeat_view(status: Any, system: int, component: int) -> DdsView:
    """VehicleStatus -> HEARTBEAT: PX4's custom mode for ``nav_state`` and the armed flag."""
    main, sub = _CUSTOM_MODE.get(int(status.nav_state), (0, 0))
    armed = int(status.arming_state) == px4.VehicleStatus.ARMING_STATE_ARMED
    base = _MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (_MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return DdsView("HEARTBEAT", system, component, custom_mode=(main << 16) | (sub << 24),
                   base_mode=base, type=2, autopilot=12, system_status=4)  # fmt: skip


# ------------------------------------------------------------------ the link
class DdsStateLink:
    """The flight's connection with its state over DDS.

    ``recv_match`` hands out, in arrival order, the DDS samples as :class:`DdsView` messages
    and the MAVLink messages that stay on MAVLink (the vehicle's copies of the state's
    streams and its HEARTBEAT are dropped: VehicleStatus says the mode); it sleeps on both
    sockets at once. Everything else is the MAVLink connection's.

    Parameters
    ----------
    conn
        The pymavlink connection (target set).
    transport
        The :class:`~quadpayload.bridge.flight.dds_transport.DdsTransport`.
    time_base
        The DDS stamps' base (:class:`DdsTimeBase`).
    on_time_base
        Called once with the time base when the first stamp has fixed it.
    mavlink_offset_s
        The vehicle's MAVLink clock minus the companion's monotonic clock (TIMESYNC), s, or
        None: moves CABLE_SENSOR's stamps (the vehicle's boot time, as the simulated encoder
        and the MAVLink path take them) onto the DDS stamps' clock when PX4 syncs those to
        the system clock; without it such readings cannot be placed and are dropped.
    """

    def __init__(
        self,
        conn: Any,
        transport: Any,
        time_base: DdsTimeBase | None = None,
        on_time_base: Callable[[DdsTimeBase], None] | None = None,
        mavlink_offset_s: float | None = None,
    ) -> None:
        self._conn = conn
        self.mavlink_offset_s = mavlink_offset_s
        #: Added to a CABLE_SENSOR stamp to put it on the DDS stamps' clock, us (None: unknown).
        self.cable_shift_us: int | None = None
        self.unplaced = 0
        self.transport = transport
        self.time_base = time_base or DdsTimeBase()
        self._on_time_base = on_time_base
        self._queue: list[DdsView] = []
        self.refused = 0
        self.dropped_mavlink = 0
        transport.keep_samples = True
        self._fds = [transport.fileno()]
        fd = getattr(conn, "fd", None)
        if isinstance(fd, int) and fd >= 0:
            self._fds.append(fd)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._conn, name)

    @property
    def conn(self) -> Any:
        return self._conn

    # -- DDS samples -> views -------------------------------------------------------------
    def _views(self, name: str, sample: Any) -> list[DdsView]:
        sys_id, comp = self._conn.target_system, self._conn.target_component
        tb = self.time_base
        fixed = tb.synced is not None
        try:
            if name == "vehicle_odometry":
                out = odometry_views(sample, tb.reading_us(sample.timestamp_sample), sys_id, comp)
            elif name == "sensor_combined":
                out = [imu_view(sample, tb.reading_us(sample.timestamp), sys_id, comp)]
            elif name == "esc_status":
                view = esc_view(sample, tb.reading_us(sample.timestamp), sys_id, comp)
                out = [] if view is None else [view]
            elif name == "vehicle_status":
                if int(sample.timestamp) < self.transport.newest_ack_us:
                    return []  # written before the command just acknowledged: superseded
                out = [heartbeat_view(sample, sys_id, comp)]
            else:  # local position, attitude: the odometry's estimate again
                return []
        except (AttributeError, TypeError, ValueError, IndexError, OverflowError):
            out = []
        if not out and name != "vehicle_status":
            self.refused += 1
        if not fixed and tb.synced is not None:
            self._time_base_fixed(tb)
        return out

    def _time_base_fixed(self, tb: DdsTimeBase) -> None:
        if not tb.synced:
            self.cable_shift_us = 0  # both on PX4's boot time
        elif self.mavlink_offset_s is not None:
            # boot -> companion monotonic (TIMESYNC) -> the DDS stamps' base
            self.cable_shift_us = int(round((tb.offset_s() - self.mavlink_offset_s) * 1e6))
        if self._on_time_base is not None:
            self._on_time_base(tb)

    def _placed(self, msg: Any) -> Any:
        """A CABLE_SENSOR on the DDS stamps' clock (None: not placeable yet)."""
        shift = self.cable_shift_us
        if shift is None:
            self.unplaced += 1
            return None
        if shift == 0:
            return msg
        fields = {k: v for k, v in msg.to_dict().items() if k != "mavpackettype"}
        fields["time_usec"] = int(msg.time_usec) + shift
        return DdsView(msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), **fields)

    def _fill(self) -> None:
        tr = self.transport
        tr.poll()
        while tr.pending:
            self._queue.extend(self._views(*tr.pending.popleft()))

    def _keep(self, msg: Any) -> bool:
        if msg.get_srcSystem() != self._conn.target_system:
            return True
        kind = msg.get_type()
        if kind in REPLACED_STREAMS or (
            kind == "HEARTBEAT" and msg.get_srcComponent() == self._conn.target_component
        ):
            self.dropped_mavlink += 1
            return False
        return True

    def recv_match(self, blocking: bool = False, timeout: float | None = None) -> Any:
        """The next message: a DDS sample's view or a MAVLink message (None on timeout)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            # MAVLink first: what waits in its socket came before the DDS samples still to be
            # taken (the vehicle sends a step's CABLE_SENSOR before its DDS topics); read
            # after them, a cable reading would reach the estimator a step late.
            msg = self._conn.recv_match(blocking=False)
            if msg is not None:
                if msg.get_type() == "CABLE_SENSOR":
                    msg = self._placed(msg)
                if msg is not None and self._keep(msg):
                    return msg
                continue
            if not self._queue:
                self._fill()
            if self._queue:
                return self._queue.pop(0)
            if not blocking:
                return None
            wait = 0.05 if deadline is None else deadline - time.monotonic()
            if wait <= 0.0:
                return None
            if len(self._fds) > 1:
                select.select(self._fds, [], [], wait)
            else:  # no MAVLink descriptor to wait on (e.g. a serial link): poll
                select.select(self._fds, [], [], min(wait, 0.001))

    def stamp_us(self, t_s: float | None) -> int:
        """A flight time (the readings' base, s) as a DDS stamp (0 if unknown)."""
        return 0 if t_s is None else self.time_base.wire_us(t_s)


def attach(session: Any, transport: Any, estimated: Any, say: Callable[[str], None]) -> Any:
    """Fly ``estimated`` on DDS: the MAVLink copies of the state's streams off, the DDS
    samples into the flight's messages, the estimator's clock on the DDS stamps' clock.

    Returns the connection to give the flight (:class:`DdsStateLink`).
    """
    from quadpayload.sim.wire.dialect import mavlink as dialect

    conn = session.conn
    for name in REPLACED_STREAMS:
        msg_id = getattr(dialect, f"MAVLINK_MSG_ID_{name}", None)
        if msg_id is not None:
            link.set_message_interval(conn, msg_id, 0.0)

    ts = session.timesync
    mavlink_offset_s = None if ts is None else ts.offset_s

    def on_time_base(tb: DdsTimeBase) -> None:
        if tb.synced:
            estimated.clock.offset_s = tb.offset_s()
            say("DDS stamps on this computer's clock (PX4's uXRCE-DDS time sync): offset 0")
            if mavlink_offset_s is None:
                say("no TIMESYNC offset: CABLE_SENSOR readings (the vehicle's clock) cannot be "
                    "placed on it and are dropped")  # fmt: skip
        else:
            say("DDS stamps in PX4's boot time (no uXRCE-DDS time sync): the MAVLink "
                "TIMESYNC offset applies")  # fmt: skip

    say("state over DDS: VehicleOdometry, SensorCombined, EscStatus, VehicleStatus (cable "
        f"sensor: {estimated.cable.name})")  # fmt: skip
    return DdsStateLink(
        conn, transport, on_time_base=on_time_base, mavlink_offset_s=mavlink_offset_s
    )
