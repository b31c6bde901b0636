"""PX4's offboard sequence over DDS against the simulated vehicle (``sim --dds``).

The test side uses px4_msgs types built from PX4's ``.msg`` text (tests/px4_msg_types.py),
not the project's declarations, and real Cyclone DDS participants on loopback; the vehicle
runs in a thread of this process.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
import time

import pytest

from quadpayload.sim.vehicle.flight_controller import Spawn
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from quadpayload.sim.wire.dds import open_participant
from tests.bridge_harness import free_udp_port
from tests.px4_msg_types import build, msg_type, next_domain

pytest.importorskip("cyclonedds")

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

OffboardControlMode = msg_type("OffboardControlMode")
ActuatorMotors = msg_type("ActuatorMotors")
VehicleCommand = msg_type("VehicleCommand")
VehicleCommandAck = msg_type("VehicleCommandAck")
VehicleOdometry = msg_type("VehicleOdometry")
VehicleStatus = msg_type("VehicleStatus")

NAV_OFFBOARD, NAV_LOITER = 14, 4
ARMED, DISARMED = 2, 1
DO_SET_MODE, ARM_DISARM = 176, 400


class Companion:
    """A ROS 2-style companion: the PX4 example's publishers and subscribers, on DDS."""

    def __init__(self, domain: int) -> None:
        dp = open_participant(domain)
        pub_qos = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                      Policy.Durability.Volatile, Policy.History.KeepLast(10))  # fmt: skip
        sub_qos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile,
                      Policy.History.KeepLast(5))  # fmt: skip

        def writer(name, cls):
            return DataWriter(dp, Topic(dp, f"rt/fmu/in/{name}", cls), qos=pub_qos)

        def reader(name, cls, depth=5):
            qos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile,
                      Policy.History.KeepLast(depth))  # fmt: skip
            return DataReader(dp, Topic(dp, f"rt/fmu/out/{name}", cls), qos=qos or sub_qos)

        self.dp = dp
        self.ocm = writer("offboard_control_mode", OffboardControlMode)
        self.motors = writer("actuator_motors", ActuatorMotors)
        self.command = writer("vehicle_command", VehicleCommand)
        self.ack = reader("vehicle_command_ack", VehicleCommandAck, 20)
        self.status = reader("vehicle_status", VehicleStatus, 50)
        self.odometry = reader("vehicle_odometry", VehicleOdometry, 50)
        self.acks: list = []
        self.statuses: list = []

    def wait_matched(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        writers = (self.ocm, self.motors, self.command)
        while not all(w.get_matched_subscriptions() for w in writers):
            assert time.monotonic() < deadline, "the vehicle's DDS readers were not discovered"
            time.sleep(0.01)

    def publish_setpoint(self, thrust: float, t_us: int, *, mode: bool = True) -> None:
        if mode:
            self.ocm.write(build(OffboardControlMode, timestamp=t_us, direct_actuator=True))
        control = [thrust] * 4 + [math.nan] * 8
        self.motors.write(build(ActuatorMotors, timestamp=t_us, control=control))

    def send_command(self, command: int, p1: float = 0.0, p2: float = 0.0) -> None:
        self.command.write(build(VehicleCommand, command=command, param1=p1, param2=p2,
                                 target_system=1, target_component=1, source_system=1,
                                 source_component=1, from_external=True))  # fmt: skip

    def take(self) -> None:
        self.acks += self.ack.take(N=20)
        self.statuses += self.status.take(N=50)

    def wait_ack(self, command: int, timeout_s: float = 30.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.take()
            for ack in self.acks:
                if ack.command == command:
                    self.acks.remove(ack)
                    return ack.result
            time.sleep(0.002)
        raise AssertionError(f"no VehicleCommandAck for {command}")


@contextlib.contextmanager
def running_vehicle(**config):
    rt = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{free_udp_port()}",),
                                      dds=True, **config))  # fmt: skip
    thread = threading.Thread(target=rt.run, daemon=True)
    thread.start()
    try:
        yield rt
    finally:
        rt.stop()
        thread.join(timeout=20)
        assert not thread.is_alive()


def test_px4_offboard_sequence_arms_and_enters_offboard():
    """PX4's ROS 2 offboard example: setpoints at 10 Hz, after ten of them DO_SET_MODE
    (1, 6) and arm; the vehicle (landed, disarmed) arms and is in OFFBOARD."""
    domain = next_domain()
    with running_vehicle(dds_domain=domain, spawn=Spawn("landed")) as rt:
        c = Companion(domain)
        c.wait_matched()
        t0 = time.monotonic()
        mode_result = arm_result = None
        for k in itertools.count():
            # 10 Hz on the companion's clock, as the example's timer; low thrust: on the ground
            c.publish_setpoint(0.05, int((time.monotonic() - t0) * 1e6))
            if k >= 10 and k % 10 == 0 and mode_result != 0:
                # As the example, after ten setpoints; again later if the vehicle (its clock
                # starting later than ours on a loaded machine) has not counted 1 s yet.
                c.send_command(DO_SET_MODE, 1.0, 6.0)
                mode_result = c.wait_ack(DO_SET_MODE)
                assert mode_result in (0, 1)  # ACCEPTED, or TEMPORARILY_REJECTED
                if mode_result == 0:
                    c.send_command(ARM_DISARM, 1.0)
                    arm_result = c.wait_ack(ARM_DISARM)
                    assert arm_result == 0
            c.take()
            last = c.statuses[-1] if c.statuses else None
            if last is not None and last.nav_state == NAV_OFFBOARD and last.arming_state == ARMED:
                break
            assert k < 300, f"no armed OFFBOARD status after {k} setpoints: {last}"
            time.sleep(0.1)
        assert rt.fc.armed and rt.fc.mode.name == "OFFBOARD"
        assert last.system_id == 1 and not last.failsafe
        # The setpoints drive the rotors now: relative thrust 0.05 is the ESC signal s with
        # f s^2 + (1 - f) s = 0.05 (PX4's thrust curve, f = THR_MDL_FAC).
        for _ in range(20):
            c.publish_setpoint(0.05, int((time.monotonic() - t0) * 1e6))
            if rt.fc.applied_motor_commands > 0:
                break
            time.sleep(0.1)
        assert rt.fc.applied_motor_commands > 0
        f = float(rt.params.params["THR_MDL_FAC"])
        signal = 0.05 if f == 0 else (-(1 - f) + math.sqrt((1 - f) ** 2 + 0.2 * f)) / (2 * f)
        assert rt.fc.last_valid_u.tolist() == pytest.approx([signal] * 4, abs=1e-6)


def test_switching_to_offboard_without_the_offboard_stream_is_refused():
    domain = next_domain()
    with running_vehicle(dds_domain=domain, spawn=Spawn("landed")) as rt:
        c = Companion(domain)
        c.wait_matched()
        c.send_command(DO_SET_MODE, 1.0, 6.0)
        assert c.wait_ack(DO_SET_MODE) == 1  # TEMPORARILY_REJECTED
        assert rt.fc.mode.name == "HOLD"


def test_px4_v1_16_status_is_on_the_versioned_topic_in_the_v1_16_layout():
    domain = next_domain()
    with running_vehicle(dds_domain=domain, dds_release="1.16", spawn=Spawn("hover")):
        dp = open_participant(domain)
        qos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile,
                  Policy.History.KeepLast(5))  # fmt: skip
        status = DataReader(dp, Topic(dp, "rt/fmu/out/vehicle_status_v1",
                                      msg_type("VehicleStatusV116")), qos=qos)  # fmt: skip
        deadline = time.monotonic() + 30.0
        got = []
        while not got:
            assert time.monotonic() < deadline, "no VehicleStatus on vehicle_status_v1"
            got = status.take(N=5)
            time.sleep(0.01)
        # Hover spawn: armed in Hold; the fields after the dropped ones are in place.
        assert got[-1].arming_state == ARMED and got[-1].nav_state == NAV_LOITER
        assert got[-1].system_id == 1 and got[-1].pre_flight_checks_pass


def _lockstep_step(c: Companion, t_prev_us: int, hover: float, timeout_s: float = 30.0) -> int:
    """Wait for the odometry of the next lockstep step; return its vehicle time, us.

    Odometry starts once the estimate model has a sample old enough (as EKF2's): until the
    first, a setpoint stamped 0 (PX4 reads it as "now") steps the vehicle on, every 0.1 s.
    """
    deadline = time.monotonic() + timeout_s
    resend = time.monotonic() + 0.1
    while time.monotonic() < deadline:
        newest = [s.timestamp for s in c.odometry.take(N=50)]
        c.take()
        if newest and max(newest) > t_prev_us:
            return max(newest)
        if t_prev_us == 0 and time.monotonic() > resend:
            c.publish_setpoint(hover, 0)
            resend = time.monotonic() + 0.1
        time.sleep(0.0002)
    raise AssertionError(f"no odometry after vehicle time {t_prev_us} us")


def test_stopping_the_offboard_stream_fails_safe_within_com_of_loss_t():
    """Lockstep: one setpoint per vehicle step. After the OffboardControlMode stream stops
    (ActuatorMotors go on), the failsafe (COM_OBL_RC_ACT = Hold) comes COM_OF_LOSS_T after
    the last OffboardControlMode, within 50 ms, on the vehicle's clock; ActuatorMotors are
    used only while in OFFBOARD."""
    domain = next_domain()
    with running_vehicle(dds_domain=domain, spawn=Spawn("hover"), lockstep=True) as rt:
        loss_s = float(rt.params.params["COM_OF_LOSS_T"])
        f = float(rt.params.params["THR_MDL_FAC"])
        u = rt.airframe.hover_speed_rad_s / rt.airframe.omega_max_rad_s
        hover = f * u * u + (1 - f) * u  # the relative thrust of hover (PX4's thrust curve)
        c = Companion(domain)
        c.wait_matched()
        # The step-0 telemetry left before we were discovered: a first setpoint starts it,
        # as the bridge does before its first tick.
        c.publish_setpoint(hover, 0)
        t_us = 0
        for _ in range(300):  # 1.2 s of vehicle time in HOLD: streamed, not used
            t_us = _lockstep_step(c, t_us, hover)
            c.publish_setpoint(hover, t_us)
        assert rt.fc.applied_motor_commands == 0
        assert rt.dds.counters["actuator_motors_unused"] == 0  # the signal was there ...
        c.send_command(DO_SET_MODE, 1.0, 6.0)
        assert c.wait_ack(DO_SET_MODE) == 0  # ... so OFFBOARD is accepted
        for _ in range(50):
            t_us = _lockstep_step(c, t_us, hover)
            c.publish_setpoint(hover, t_us)
        t_last_mode_us = t_us
        applied = rt.fc.applied_motor_commands
        assert applied >= 49
        c.statuses.clear()
        failsafe = None
        for _ in range(int((loss_s + 0.5) / 0.004)):
            t_us = _lockstep_step(c, t_us, hover)
            c.publish_setpoint(hover, t_us, mode=False)  # the OffboardControlMode stream stops
            failsafe = next((s for s in c.statuses if s.failsafe), None)
            if failsafe is not None:
                break
        assert failsafe is not None, "no failsafe VehicleStatus"
        assert failsafe.nav_state == NAV_LOITER and failsafe.arming_state == ARMED
        delay_s = (failsafe.nav_state_timestamp - t_last_mode_us) * 1e-6
        assert loss_s <= delay_s <= loss_s + 0.05, delay_s
        # In HOLD the ActuatorMotors that still arrive are not applied.
        before = rt.fc.applied_motor_commands
        for _ in range(20):
            t_us = _lockstep_step(c, t_us, hover)
            c.publish_setpoint(0.0, t_us, mode=False)
        assert rt.fc.applied_motor_commands == before
        assert rt.fc.mode.name == "HOLD"
