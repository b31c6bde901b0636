"""The bridge's uXRCE-DDS transport: motor commands, offboard signal and commands on DDS.

Against PX4 >= v1.14 direct motor control is DDS only (DESIGN.md). With ``--transport dds``
the bridge keeps its MAVLink link for what PX4 serves there (heartbeat, parameters, TIMESYNC,
the cable sensor; PAYLOAD_STATE on ``--state-source truth``) and moves onto PX4's ROS 2
topics; on the estimate its state comes over DDS too (:mod:`.dds_state`):

- **OffboardControlMode**, written from the control loop with every command (PX4 wants
  it at more than 2 Hz; a lockstep vehicle's clock may run faster than the wall clock, so
  it is tied to the loop, not to a timer);
- **ActuatorMotors** (``--output actuator-motors``): the law's rotor speeds as PX4's
  relative thrusts (:mod:`quadpayload.sim.wire.px4_thrust`, THR_MDL_FAC), PX4 motor order,
  the rest NaN; ``timestamp_sample`` is the vehicle time of the telemetry the command
  answers; or **VehicleThrustSetpoint + VehicleTorqueSetpoint** (``--output thrust-torque``):
  the same thrusts as PX4's normalized thrust and torque
  (:mod:`quadpayload.sim.wire.px4_mixing`), which PX4's allocator turns back into them;
- **VehicleCommand**: DO_SET_MODE (1, main, sub), COMPONENT_ARM_DISARM, answered by
  VehicleCommandAck and confirmed by VehicleStatus.

It subscribes VehicleOdometry, VehicleStatus, VehicleLocalPosition, VehicleAttitude,
SensorCombined, VehicleCommandAck and EscStatus; the newest of each is kept with a count
(:meth:`DdsTransport.poll`), VehicleStatus and the acks drive the commands; with
:attr:`DdsTransport.keep_samples` every sample is queued in arrival order for the state.

Time: ``timestamp`` fields are written on the companion's system clock (what a ROS 2 node
stamps with, :func:`companion_clock_us`); PX4's client maps them to its own clock with the
offset of its time sync with the agent (UXRCE_DDS_SYNCT), or takes them as "now" without.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from quadpayload.bridge.flight.connection import MODES, CommandRefusedError, LinkError
from quadpayload.bridge.flight.outputs import check_command
from quadpayload.sim.wire import dds as px4
from quadpayload.sim.wire.px4_mixing import setpoints_from_thrusts
from quadpayload.sim.wire.px4_thrust import check_thrust_model_factor, thrust_from_signal

log = logging.getLogger(__name__)

#: Topics the bridge reads (PX4's /fmu/out).
SUBSCRIPTIONS = ("vehicle_odometry", "vehicle_status", "vehicle_local_position",
                 "vehicle_attitude", "sensor_combined", "vehicle_command_ack",
                 "esc_status")  # fmt: skip
#: Topics the bridge writes (PX4's /fmu/in).
PUBLICATIONS = ("offboard_control_mode", "actuator_motors", "vehicle_thrust_setpoint",
                "vehicle_torque_setpoint", "vehicle_command")  # fmt: skip
_ACCEPTED = px4.VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED
_IN_PROGRESS = px4.VehicleCommandAck.VEHICLE_CMD_RESULT_IN_PROGRESS
_NAV_STATE = {
    "offboard": px4.VehicleStatus.NAVIGATION_STATE_OFFBOARD,
    "hold": px4.VehicleStatus.NAVIGATION_STATE_AUTO_LOITER,
    "land": px4.VehicleStatus.NAVIGATION_STATE_AUTO_LAND,
}
#: MAV_COMP_ID_ONBOARD_COMPUTER
_COMPANION_COMPONENT = 191
#: Samples kept for the state at most (older ones are dropped when nobody takes them).
MAX_PENDING = 4096


def companion_clock_us() -> int:
    """The companion's system time, us: the clock ROS 2 nodes stamp px4_msgs with and a
    MicroXRCEAgent on this computer synchronizes PX4's client to."""
    return time.time_ns() // 1000


class DdsTransport:
    """DDS participant with the bridge's readers and writers.

    Parameters
    ----------
    domain_id, release, namespace
        DDS domain (PX4's UXRCE_DDS_DOM_ID), PX4 release (``1.15`` or ``1.16``: message
        layouts and versioned topic names), PX4's UXRCE_DDS_NS.
    target_system, target_component
        The flight controller's ids (VehicleCommand targets).
    clock_us
        Our microsecond clock for message ``timestamp`` fields (default: the system clock,
        :func:`companion_clock_us`; PX4's client maps it with its time sync).
    """

    def __init__(
        self,
        domain_id: int = 0,
        release: str = px4.DEFAULT_RELEASE,
        namespace: str = "",
        target_system: int = 1,
        target_component: int = 1,
        clock_us: Callable[[], int] | None = None,
    ) -> None:
        from cyclonedds.core import Listener
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self.release = release
        self.target = (target_system, target_component)
        self.clock_us = clock_us or companion_clock_us
        self.participant = px4.open_participant(domain_id)
        # Cyclone DDS's listener thread pokes this socket pair when a sample arrives, so a
        # loop can sleep on it beside the MAVLink socket (fileno).
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        listener = Listener(on_data_available=self._poke)
        self._readers = {}
        self._writers = {}
        for name in SUBSCRIPTIONS:
            topic = Topic(self.participant, px4.topic_name(name, release, namespace),
                          px4.topic_type(name, release))  # fmt: skip
            self._readers[name] = DataReader(self.participant, topic,
                                             qos=px4.companion_reader_qos(),
                                             listener=listener)  # fmt: skip
        for name in PUBLICATIONS:
            topic = Topic(self.participant, px4.topic_name(name, release, namespace),
                          px4.topic_type(name, release))  # fmt: skip
            self._writers[name] = DataWriter(self.participant, topic,
                                             qos=px4.companion_writer_qos())  # fmt: skip
        self.latest: dict[str, Any] = {}
        self.counts: dict[str, int] = {name: 0 for name in SUBSCRIPTIONS}
        self.acks: list[px4.VehicleCommandAck] = []
        #: Queue every sample in :attr:`pending` (the state over DDS takes them from there).
        self.keep_samples = False
        #: The newest VehicleCommandAck's ``timestamp`` (PX4's stamps), us.
        self.newest_ack_us = 0
        self.pending: deque[tuple[str, Any]] = deque(maxlen=MAX_PENDING)

    def _poke(self, _reader: Any) -> None:
        try:
            self._wake_w.send(b"\x00")
        except (BlockingIOError, OSError):
            pass  # already poked (the buffer is full) or closing

    def fileno(self) -> int:
        """A descriptor that becomes readable when a sample arrives."""
        return self._wake_r.fileno()

    def poll(self) -> None:
        """Take what arrived: the newest sample of each topic, every command ack; with
        :attr:`keep_samples` every sample into :attr:`pending`, in the order written."""
        # Only when Cyclone DDS has poked: a take on seven empty readers costs more than the
        # control step's own work (the flight loop polls between every two messages).
        poked = False
        try:
            while self._wake_r.recv(4096):
                poked = True
        except (BlockingIOError, OSError):
            pass
        if not poked:
            return
        new: list[tuple[int, str, Any]] = []
        for name, reader in self._readers.items():
            for sample in reader.take(N=64):
                info = getattr(sample, "sample_info", None)
                if info is not None and not info.valid_data:
                    continue
                self.latest[name] = sample
                self.counts[name] += 1
                if name == "vehicle_command_ack":
                    self.acks.append(sample)
                    self.newest_ack_us = max(self.newest_ack_us, int(sample.timestamp))
                elif self.keep_samples:
                    new.append((info.source_timestamp if info is not None else 0, name, sample))
        new.sort(key=lambda item: item[0])
        self.pending.extend((name, sample) for _, name, sample in new)

    def wait_matched(self, timeout_s: float) -> None:
        """Wait until the vehicle's readers have matched our writers (DDS discovery): a
        command written before that is lost, and a lockstep vehicle would wait for it.

        Raises
        ------
        LinkError
            After ``timeout_s`` without a match.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(w.get_matched_subscriptions() for w in self._writers.values()):
                return
            time.sleep(0.01)
        missing = [n for n, w in self._writers.items() if not w.get_matched_subscriptions()]
        raise LinkError(f"no DDS reader of {', '.join(missing)} after {timeout_s:g} s: is the "
                        "vehicle's uXRCE-DDS client (and a MicroXRCEAgent) on this DDS domain "
                        "and PX4 release?")  # fmt: skip

    def write(self, name: str, sample: Any) -> None:
        self._writers[name].write(sample)

    @property
    def nav_state(self) -> int | None:
        status = self.latest.get("vehicle_status")
        return None if status is None else int(status.nav_state)

    @property
    def armed(self) -> bool | None:
        status = self.latest.get("vehicle_status")
        if status is None:
            return None
        return int(status.arming_state) == px4.VehicleStatus.ARMING_STATE_ARMED

    # ---------------------------------------------------------------------------- commands
    def command(
        self,
        command: int,
        params: Sequence[float],
        pump: Callable[[float], None],
        timeout_s: float = 3.0,
        retries: int = 6,
    ) -> int:
        """Write a VehicleCommand and wait for its VehicleCommandAck; rewrite on silence.

        ``pump(timeout_s)`` keeps the MAVLink side served meanwhile (telemetry, the
        commands of a lockstep tick). Returns the result (ACCEPTED = 0).

        Raises
        ------
        LinkError
            Without an acknowledgement after ``retries`` attempts.
        """
        p = [float(v) for v in params] + [0.0] * 7
        for attempt in range(retries):
            self.acks.clear()
            self.write("vehicle_command", px4.VehicleCommand(
                timestamp=self.clock_us(), param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                param5=p[4], param6=p[5], param7=p[6], command=int(command),
                target_system=self.target[0], target_component=self.target[1],
                source_system=self.target[0], source_component=_COMPANION_COMPONENT,
                confirmation=min(attempt, 255), from_external=True,
            ))  # fmt: skip
            deadline = time.monotonic() + timeout_s / retries
            while time.monotonic() < deadline:
                pump(0.005)
                self.poll()
                for ack in self.acks:
                    if int(ack.command) == int(command) and int(ack.result) != _IN_PROGRESS:
                        return int(ack.result)
        raise LinkError(f"no VehicleCommandAck for command {command} after {timeout_s:g} s "
                        "over DDS: is the vehicle's uXRCE-DDS client (and agent) running on "
                        "this DDS domain?")  # fmt: skip

    def close(self) -> None:
        self._readers.clear()
        self._writers.clear()
        self.participant = None
        self._wake_r.close()
        self._wake_w.close()


class DdsCommander:
    """Mode and arming over DDS, with the signatures of :mod:`bridge.connection`'s
    ``set_mode`` and ``arm`` (the flight calls either)."""

    def __init__(self, transport: DdsTransport) -> None:
        self.transport = transport

    def _pump_for(self, conn: Any, on_message: Callable[[Any], None] | None):
        def pump(timeout_s: float) -> None:
            msg = conn.recv_match(blocking=True, timeout=timeout_s)
            if msg is not None and on_message is not None:
                on_message(msg)

        return pump

    def set_mode(
        self,
        conn: Any,
        mode: str,
        *,
        armed: bool = True,
        on_message: Callable[[Any], None] | None = None,
        timeout_s: float = 3.0,
    ) -> None:
        """DO_SET_MODE (param1 1 = custom mode, param2 main, param3 sub) as VehicleCommand.

        Raises
        ------
        CommandRefusedError
            If the vehicle refuses.
        """
        main, sub = MODES[mode]
        result = self.transport.command(
            px4.VehicleCommand.VEHICLE_CMD_DO_SET_MODE, (1.0, main, sub),
            self._pump_for(conn, on_message), timeout_s,
        )  # fmt: skip
        if result != _ACCEPTED:
            raise CommandRefusedError(f"vehicle refused mode {mode.upper()} over DDS "
                                      f"(result {result})")  # fmt: skip

    def arm(
        self,
        conn: Any,
        arm: bool = True,
        on_message: Callable[[Any], None] | None = None,
        timeout_s: float = 3.0,
    ) -> None:
        """COMPONENT_ARM_DISARM as VehicleCommand."""
        result = self.transport.command(
            px4.VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,),
            self._pump_for(conn, on_message), timeout_s,
        )  # fmt: skip
        if result != _ACCEPTED:
            what = "arming" if arm else "disarming"
            raise CommandRefusedError(f"vehicle refused {what} over DDS (result {result})")


class ActuatorMotorsOutput:
    """Motor commands as ActuatorMotors, with OffboardControlMode{direct_actuator} beside.

    ``send(u_px4)`` takes the bridge's normalized rotor speeds (omega / QP_OMEGA_MAX, PX4
    motor order), maps them through PX4's thrust curve (THR_MDL_FAC) to relative thrusts,
    and writes OffboardControlMode then ActuatorMotors (that order: a lockstep vehicle
    steps on the motors).

    Parameters
    ----------
    transport
        The DDS transport.
    thr_mdl_fac
        The vehicle's THR_MDL_FAC.
    sample_time_us
        Gives the ``timestamp_sample`` of the next command: the vehicle time (us) of the
        telemetry it answers (0 if unknown).
    """

    def __init__(
        self,
        transport: DdsTransport,
        thr_mdl_fac: float,
        sample_time_us: Callable[[], int] | None = None,
    ) -> None:
        self.transport = transport
        self.thr_mdl_fac = check_thrust_model_factor(thr_mdl_fac)
        self.sample_time_us = sample_time_us or (lambda: 0)
        self.sent = 0

    def send(self, u_px4: Sequence[float]) -> None:
        u = check_command(u_px4)
        thrust = thrust_from_signal(u, self.thr_mdl_fac)
        control = [math.nan] * px4.ActuatorMotors.NUM_CONTROLS
        control[: len(thrust)] = [float(v) for v in thrust]
        now = self.transport.clock_us()
        tr = self.transport
        tr.write("offboard_control_mode",
                 px4.OffboardControlMode(timestamp=now, direct_actuator=True))  # fmt: skip
        tr.write(
            "actuator_motors",
            px4.ActuatorMotors(
                timestamp=now, timestamp_sample=int(self.sample_time_us()), control=control
            ),
        )
        self.sent += 1
        tr.poll()

    def close(self) -> None:
        """Nothing to release: the transport belongs to the caller."""


class ThrustTorqueOutput(ActuatorMotorsOutput):
    """Motor commands as VehicleThrustSetpoint + VehicleTorqueSetpoint, with
    OffboardControlMode{thrust_and_torque} beside (PX4's allocator keeps its job).

    The law's motor thrusts (as for ActuatorMotors) become PX4's normalized collective
    thrust and torques through PX4's mixing of the airframe (CA_ROTOR*); written in the order
    mode, thrust, torque (a lockstep vehicle steps on the torque).

    Parameters
    ----------
    airframe
        ``airframe()``: the airframe the vehicle allocates for (the flight's, which follows
        a live parameter change).
    """

    def __init__(
        self,
        transport: DdsTransport,
        thr_mdl_fac: float,
        airframe: Callable[[], Any],
        sample_time_us: Callable[[], int] | None = None,
    ) -> None:
        super().__init__(transport, thr_mdl_fac, sample_time_us)
        self.airframe = airframe

    def send(self, u_px4: Sequence[float]) -> None:
        u = check_command(u_px4)
        torque, thrust = setpoints_from_thrusts(thrust_from_signal(u, self.thr_mdl_fac),
                                                self.airframe())  # fmt: skip
        now = self.transport.clock_us()
        sample = int(self.sample_time_us())
        tr = self.transport
        tr.write("offboard_control_mode",
                 px4.OffboardControlMode(timestamp=now, thrust_and_torque=True))  # fmt: skip
        tr.write(
            "vehicle_thrust_setpoint",
            px4.VehicleThrustSetpoint(
                timestamp=now, timestamp_sample=sample, xyz=[float(v) for v in thrust]
            ),
        )
        tr.write(
            "vehicle_torque_setpoint",
            px4.VehicleTorqueSetpoint(
                timestamp=now, timestamp_sample=sample, xyz=[float(v) for v in torque]
            ),
        )
        self.sent += 1
        tr.poll()
