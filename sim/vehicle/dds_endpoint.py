"""The vehicle's uXRCE-DDS endpoint: PX4's ``/fmu/in`` and ``/fmu/out`` topics on Cyclone DDS.

What a PX4 flight controller with its ``uxrce_dds_client`` and a MicroXRCEAgent put on DDS,
here as one DDS participant in the vehicle process (``quadpayload sim --dds``), beside the
MAVLink links:

- read: OffboardControlMode (the offboard signal, :mod:`.dds_offboard`), ActuatorMotors
  (motor thrusts, used in OFFBOARD with ``direct_actuator`` only), VehicleThrustSetpoint
  and VehicleTorqueSetpoint (PX4's normalized units, with ``thrust_and_torque``: allocated
  with PX4's mixing, :mod:`quadpayload.sim.wire.px4_mixing`), VehicleCommand (arm,
  DO_SET_MODE, land, takeoff, hold, termination; answered with VehicleCommandAck);
- written at PX4's rates (:data:`.dds_telemetry.RATES_HZ`, vehicle time): VehicleOdometry,
  VehicleLocalPosition, VehicleAttitude, SensorCombined, EscStatus (from the sensor models,
  as the MAVLink telemetry), VehicleStatus (and at once when it changes).

Time, as PX4's uxrce_dds_client handles it (UXRCE_DDS_SYNCT): with time sync on, the client
measures the offset between the agent's clock and PX4's boot time (its session's time sync,
once a second) and adds it to every ``timestamp`` / ``timestamp_sample`` it writes (and maps
what it reads back with ``min(stamp - offset, now)``). Here the agent's clock is this
computer's system clock (``time.time``), as a MicroXRCEAgent's is. What it reads is timed by
arrival (the offboard signal) and ordered by the sender's own stamps (a duplicated or
reordered motor command is dropped), so the offset is not applied on input. A lockstep
vehicle does not sync (offset 0, boot time on the wire): its clock does not run with the
agent's, which is why PX4's documentation turns UXRCE_DDS_SYNCT off in simulation; nor does a
vehicle that serves UXRCE_DDS_SYNCT = 0.

Samples are taken on the vehicle's thread (:meth:`DdsVehicle.poll`), in the order they were
written; a socket pair poked by Cyclone DDS's listener thread lets the lockstep loop sleep
until one arrives (:meth:`DdsVehicle.fileno`).
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cyclonedds.core import Listener
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.vehicle import dds_telemetry as dt
from quadpayload.sim.vehicle.dds_offboard import ActuatorCommandError, OffboardSignal, motor_signals
from quadpayload.sim.vehicle.flight_controller import Mode
from quadpayload.sim.wire import dds as px4
from quadpayload.sim.wire.dialect import mavlink as mav
from quadpayload.sim.wire.px4_mixing import effectiveness, normalized_mix, thrusts_from_setpoints
from quadpayload.sim.wire.px4_thrust import signal_from_thrust

log = logging.getLogger(__name__)

#: Prefix of the message type names the runtime's dispatcher sees for DDS samples.
DDS_TYPE_PREFIX = "DDS:"
#: Topics the vehicle reads (PX4's /fmu/in).
IN_TOPICS = ("offboard_control_mode", "actuator_motors", "vehicle_thrust_setpoint",
             "vehicle_torque_setpoint", "vehicle_command")  # fmt: skip
#: Topics the vehicle writes (PX4's /fmu/out).
OUT_TOPICS = ("vehicle_odometry", "vehicle_local_position", "vehicle_attitude",
              "sensor_combined", "esc_status", "vehicle_status", "vehicle_command_ack")  # fmt: skip
#: VehicleCommands taken over DDS (the rest are answered UNSUPPORTED, as over MAVLink).
DDS_COMMANDS = frozenset((
    px4.VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM,
    px4.VehicleCommand.VEHICLE_CMD_DO_SET_MODE,
    px4.VehicleCommand.VEHICLE_CMD_NAV_LAND,
    px4.VehicleCommand.VEHICLE_CMD_NAV_TAKEOFF,
    px4.VehicleCommand.VEHICLE_CMD_NAV_LOITER_UNLIM,
    mav.MAV_CMD_DO_FLIGHTTERMINATION,
))  # fmt: skip
#: VehicleStatus goes out at once on a change, but at most this often, s (vehicle time).
STATUS_MIN_INTERVAL_S = 0.004
#: PX4's client re-measures the time offset this often, s (uxrce_dds_client.cpp).
TIMESYNC_PERIOD_S = 1.0


def agent_clock_us() -> int:
    """The agent's clock: this computer's system time, us (what ROS 2 nodes stamp with)."""
    return time.time_ns() // 1000


@dataclass(frozen=True)
class DdsSample:
    """One received sample, shaped for the runtime's dispatcher (``get_type``)."""

    topic: str
    data: Any
    source_ns: int

    def get_type(self) -> str:
        return DDS_TYPE_PREFIX + self.topic


def nav_state_of(mode: Mode, terminated: bool) -> int:
    """PX4's VehicleStatus nav_state for a flight-controller mode."""
    s = px4.VehicleStatus
    if terminated:
        return s.NAVIGATION_STATE_TERMINATION
    return {
        Mode.OFFBOARD: s.NAVIGATION_STATE_OFFBOARD,
        Mode.HOLD: s.NAVIGATION_STATE_AUTO_LOITER,
        Mode.LAND: s.NAVIGATION_STATE_AUTO_LAND,
        Mode.TAKEOFF: s.NAVIGATION_STATE_AUTO_TAKEOFF,
    }[mode]


class DdsVehicle:
    """The DDS side of the simulated vehicle (see the module docstring).

    Parameters
    ----------
    fc
        The flight controller (:class:`quadpayload.sim.vehicle.flight_controller.FlightController`).
    motor_command
        ``motor_command(signals, time_usec, source, signal=False) -> bool``: the runtime's
        motor path (the stale-sample check, the rotors at once in real time).
    run_command
        ``run_command(command, params) -> MAV_RESULT``: the runtime's command handling, the
        same as for COMMAND_LONG.
    airframe
        ``airframe()``: the current airframe (thrust-and-torque mixing).
    sys_id, comp_id
        The vehicle's MAVLink ids (VehicleCommand targets, VehicleStatus).
    domain_id, release, namespace
        DDS domain, PX4 release of the message layouts and topic names (``1.15``,
        ``1.16``), PX4's UXRCE_DDS_NS.
    every_call
        Topics written at every :meth:`publish_due` call instead of at PX4's rate (lockstep:
        the odometry of every step, as the MAVLink side sends ATTITUDE of every step).
    time_sync
        Offset the timestamps to the agent's clock as PX4's client does (see the module
        docstring); False: PX4's boot time on the wire.

    Raises
    ------
    DdsError
        If the DDS participant cannot be created.
    """

    #: What :meth:`DdsSample.get_type` starts with (the runtime dispatches on it).
    type_prefix = DDS_TYPE_PREFIX

    def __init__(
        self,
        fc: Any,
        motor_command: Callable[..., bool],
        run_command: Callable[[int, Sequence[float]], int],
        airframe: Callable[[], Any],
        sys_id: int,
        comp_id: int,
        domain_id: int = 0,
        release: str = px4.DEFAULT_RELEASE,
        namespace: str = "",
        every_call: tuple[str, ...] = (),
        time_sync: bool = False,
    ) -> None:
        self.fc = fc
        self.time_sync = time_sync
        #: Agent clock minus vehicle boot time, us (PX4's session time offset).
        self.time_offset_us = 0
        self._next_sync_s = 0.0
        self._now_us = 0
        self.motor_command = motor_command
        self.every_call = frozenset(every_call)
        self.run_command = run_command
        self.airframe = airframe
        self._mix: tuple[Any, Any] = (None, None)
        self._thrust: list[float] | None = None
        self.sys_id, self.comp_id = sys_id, comp_id
        self.release = release
        self.signal = OffboardSignal()
        self.counters: dict[str, int] = {
            "dds_in": 0, "dds_out": 0, "actuator_motors": 0, "actuator_motors_unused": 0,
            "actuator_motors_refused": 0, "torque_setpoints": 0, "torque_setpoints_unused": 0,
            "vehicle_commands": 0,
        }  # fmt: skip
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.participant = px4.open_participant(domain_id)
        listener = Listener(on_data_available=self._poke)
        self._readers: dict[str, DataReader] = {}
        self._writers: dict[str, DataWriter] = {}
        for name in IN_TOPICS:
            topic = Topic(self.participant, px4.topic_name(name, release, namespace),
                          px4.topic_type(name, release))  # fmt: skip
            self._readers[name] = DataReader(self.participant, topic, qos=px4.px4_reader_qos(),
                                             listener=listener)  # fmt: skip
        for name in OUT_TOPICS:
            topic = Topic(self.participant, px4.topic_name(name, release, namespace),
                          px4.topic_type(name, release))  # fmt: skip
            self._writers[name] = DataWriter(self.participant, topic, qos=px4.px4_writer_qos())
        self._next_s = {name: 0.0 for name in dt.RATES_HZ}
        self._status_key: tuple | None = None
        self._status_sent_s = -math.inf
        self._nav_state: int | None = None
        self._nav_state_us = 0
        self._armed_us = 0
        self._was_armed = False

    # ---------------------------------------------------------------------------- input
    def _poke(self, _reader: Any) -> None:
        try:
            self._wake_w.send(b"\x00")
        except (BlockingIOError, OSError):
            pass  # already poked (the buffer is full) or closing

    def fileno(self) -> int:
        """A descriptor that becomes readable when a sample arrives."""
        return self._wake_r.fileno()

    def poll(self) -> list[DdsSample]:
        """Every sample that arrived, in the order the writers wrote them."""
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass
        out: list[DdsSample] = []
        for name, reader in self._readers.items():
            for sample in reader.take(N=256):
                info = getattr(sample, "sample_info", None)
                if info is not None and not info.valid_data:
                    continue
                stamp = info.source_timestamp if info is not None else 0
                out.append(DdsSample(name, sample, stamp))
        out.sort(key=lambda s: s.source_ns)
        self.counters["dds_in"] += len(out)
        return out

    def handle(self, sample: DdsSample, now_s: float, params: Any) -> bool:
        """Take one sample; return whether it was a motor command (a lockstep step)."""
        if sample.topic == "offboard_control_mode":
            self._on_offboard_control_mode(sample.data, now_s)
        elif sample.topic == "actuator_motors":
            self._on_actuator_motors(sample.data, now_s, params)
            return True
        elif sample.topic == "vehicle_thrust_setpoint":
            self._thrust = [float(v) for v in sample.data.xyz]
        elif sample.topic == "vehicle_torque_setpoint":
            self._on_torque_setpoint(sample.data, now_s, params)
            return True
        elif sample.topic == "vehicle_command":
            self._on_vehicle_command(sample.data)
        return False

    def _on_offboard_control_mode(self, msg: px4.OffboardControlMode, now_s: float) -> None:
        if self.signal.take(msg, now_s):
            self.fc.offboard_signal(now_s)
        elif self.signal.asks_unsupported(msg) and not self.signal.unsupported_said:
            self.signal.unsupported_said = True
            self.fc.events.append(
                _event(
                    mav.MAV_SEVERITY_WARNING, "Offboard: only direct_actuator control is simulated"
                )
            )

    def _on_actuator_motors(self, msg: px4.ActuatorMotors, now_s: float, params: Any) -> bool:
        self.counters["actuator_motors"] += 1
        loss_s = float(params["COM_OF_LOSS_T"])
        if not self.signal.enabled("direct_actuator", now_s, loss_s):
            self.counters["actuator_motors_unused"] += 1
            return False
        try:
            signals = motor_signals(list(msg.control), 4, float(params["THR_MDL_FAC"]))
        except ActuatorCommandError:
            self.counters["actuator_motors_refused"] += 1
            self.fc.refused_motor_commands += 1
            return False
        return self.motor_command(signals, int(msg.timestamp), "dds", signal=False)

    def _on_torque_setpoint(
        self, msg: px4.VehicleTorqueSetpoint, now_s: float, params: Any
    ) -> bool:
        """The torque setpoint completes a thrust-and-torque command (it comes after the
        thrust): PX4's mixing gives the motor thrusts, the thrust curve the signals."""
        self.counters["torque_setpoints"] += 1
        torque = [float(v) for v in msg.xyz]
        loss_s = float(params["COM_OF_LOSS_T"])
        values = [*torque, *(self._thrust or [])]
        if (
            not self.signal.enabled("thrust_and_torque", now_s, loss_s)
            or self._thrust is None
            or not all(math.isfinite(v) and abs(v) <= 1.0 for v in values)
        ):
            self.counters["torque_setpoints_unused"] += 1
            return False
        airframe = self.airframe()
        if self._mix[0] is not airframe:
            self._mix = (airframe, normalized_mix(effectiveness(airframe))[0])
        thrusts = thrusts_from_setpoints(torque, self._thrust, self._mix[1])
        signals = signal_from_thrust(thrusts, float(params["THR_MDL_FAC"]))
        return self.motor_command(signals, int(msg.timestamp), "dds", signal=False)

    def _on_vehicle_command(self, cmd: px4.VehicleCommand) -> None:
        if cmd.target_system not in (0, self.sys_id) or cmd.target_component not in (
            0, self.comp_id,
        ):  # fmt: skip
            return
        self.counters["vehicle_commands"] += 1
        command = int(cmd.command)
        params = (cmd.param1, cmd.param2, cmd.param3, cmd.param4, cmd.param5, cmd.param6,
                  cmd.param7)  # fmt: skip
        if command not in DDS_COMMANDS:
            result = mav.MAV_RESULT_UNSUPPORTED
        else:
            try:
                result = self.run_command(command, params)
            except (ValueError, OverflowError):  # NaN/inf where an integer is needed
                result = mav.MAV_RESULT_DENIED
        self._write("vehicle_command_ack", px4.VehicleCommandAck(
            timestamp=self._now_us + self.time_offset_us, command=command, result=int(result),
            target_system=int(cmd.source_system), target_component=int(cmd.source_component),
            from_external=False,
        ))  # fmt: skip

    # --------------------------------------------------------------------------- output
    def _write(self, name: str, sample: Any) -> None:
        self._writers[name].write(sample)
        self.counters["dds_out"] += 1

    def publish_due(
        self, now_s: float, snapshot: Callable[[], Any], omega_max_rad_s: float
    ) -> None:
        """Write every topic due at ``now_s`` (vehicle time); ``snapshot()`` is built once,
        only if one is due."""
        now_us = self._now_us = int(round(now_s * 1e6))
        if self.time_sync and now_s >= self._next_sync_s:
            self._next_sync_s = now_s + TIMESYNC_PERIOD_S
            self.time_offset_us = agent_clock_us() - now_us
        off = self.time_offset_us
        fc = self.fc
        self._track_status(now_us)
        snap = None
        for name, hz in dt.RATES_HZ.items():
            if name == "vehicle_status":
                continue
            if name not in self.every_call and now_s + 1e-9 < self._next_s[name]:
                continue
            nxt = self._next_s[name] + 1.0 / hz
            self._next_s[name] = nxt if nxt > now_s else now_s + 1.0 / hz
            if snap is None:
                snap = snapshot()
            if name == "vehicle_odometry":
                msg = dt.vehicle_odometry(snap, off)
            elif name == "vehicle_local_position":
                msg = dt.vehicle_local_position(snap, self.release, off)
            elif name == "vehicle_attitude":
                msg = dt.vehicle_attitude(snap, off)
            elif name == "sensor_combined":
                msg = dt.sensor_combined(snap, int(1e6 / hz), off)
            else:
                msg = dt.esc_status(snap, omega_max_rad_s, fc.armed, off)
            if msg is not None:  # None: no estimate sample old enough yet (as over MAVLink)
                self._write(name, msg)
        key = (fc.armed, self._nav_state, fc.failsafe)
        due = now_s - self._status_sent_s >= 1.0 / dt.RATES_HZ["vehicle_status"] - 1e-9
        changed = key != self._status_key and now_s - self._status_sent_s >= STATUS_MIN_INTERVAL_S
        if due or changed:
            self._status_key = key
            self._status_sent_s = now_s
            state = dt.CommanderState(fc.armed, self._nav_state, fc.failsafe, self._nav_state_us,
                                      self._armed_us, self.sys_id, self.comp_id)  # fmt: skip
            self._write("vehicle_status", dt.vehicle_status(now_us, state, self.release, off))

    def _track_status(self, now_us: int) -> None:
        nav = nav_state_of(self.fc.mode, self.fc.terminated)
        if nav != self._nav_state:
            self._nav_state, self._nav_state_us = nav, now_us
        if self.fc.armed and not self._was_armed:
            self._armed_us = now_us
        self._was_armed = self.fc.armed

    def close(self) -> None:
        """Leave the DDS domain (readers and writers go with the participant)."""
        self._readers.clear()
        self._writers.clear()
        self.participant = None
        self._wake_r.close()
        self._wake_w.close()


def _event(severity: int, text: str) -> Any:
    from quadpayload.sim.vehicle.flight_controller import Event

    return Event(severity, text)


def open_dds_endpoint(
    runtime: Any, commands: Any, motor_command: Callable[..., bool]
) -> DdsVehicle:
    """The endpoint of a :class:`~quadpayload.sim.vehicle.runtime.VehicleRuntime` (its
    config's DDS domain, release, namespace); VehicleCommands go through ``commands``, the
    same command service as COMMAND_LONG, motor commands through the runtime's
    ``motor_command``. On failure the runtime's links are closed."""
    config = runtime.config
    try:
        return DdsVehicle(
            runtime.fc,
            motor_command,
            lambda command, params: commands.run(command, params, [], None),
            lambda: runtime.airframe,
            runtime.sys_id,
            runtime.comp_id,
            domain_id=config.dds_domain,
            release=config.dds_release,
            namespace=config.dds_namespace,
            every_call=("vehicle_odometry",) if config.lockstep else (),
            time_sync=not config.lockstep
            and float(runtime.params.params.get("UXRCE_DDS_SYNCT", 1.0)) != 0.0,
        )
    except QuadPayloadError:
        runtime.close()
        raise
