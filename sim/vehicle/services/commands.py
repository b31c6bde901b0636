"""Commands: COMMAND_LONG / COMMAND_INT with COMMAND_ACK, and the legacy SET_MODE.

Arming, modes (DO_SET_MODE, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_UNLIM), flight termination,
stream rates (SET/GET_MESSAGE_INTERVAL, per link as PX4 keeps them), REQUEST_MESSAGE and
AUTOPILOT_VERSION. NaN or inf where an integer is needed is DENIED, never a crash.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.vehicle.flight_controller import (
    FORCE_DISARM_MAGIC,
    Event,
    Mode,
    decode_custom_mode,
)
from quadpayload.sim.vehicle.mavlink_link import Channel, Link
from quadpayload.sim.wire.dialect import mavlink as mav

if TYPE_CHECKING:
    from quadpayload.sim.vehicle.runtime import VehicleRuntime

#: PX4 v1.14.0 release, as AUTOPILOT_VERSION encodes it (major, minor, patch, type).
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
)


def _int_or_zero(value: float) -> int:
    return 0 if math.isnan(value) else int(value)


def autopilot_version(sys_id: int) -> mav.MAVLink_message:
    """AUTOPILOT_VERSION with PX4's capabilities and a uid stable for the system id."""
    digest = hashlib.sha256(f"quadpayload-sim-{sys_id}".encode()).digest()
    uid = int.from_bytes(digest[:8], "little") & 0x7FFFFFFFFFFFFFFF
    return mav.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid,
        list(digest[8:26]),
    )  # fmt: skip


class CommandService:
    """COMMAND_LONG / COMMAND_INT / SET_MODE for the vehicle's flight controller."""

    #: The messages it handles.
    MESSAGES: tuple[str, ...] = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE")

    def __init__(self, vehicle: VehicleRuntime) -> None:
        self.vehicle = vehicle

    def handlers(self) -> dict[str, Callable[[Any, Channel], None]]:
        return {
            "COMMAND_LONG": self.on_command_long,
            "COMMAND_INT": self.on_command_int,
            "SET_MODE": self.on_set_mode,
        }

    def on_command_long(self, msg: Any, ch: Channel) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)  # fmt: skip
        self._command(msg, ch, int(msg.command), params)

    def on_command_int(self, msg: Any, ch: Channel) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg, ch, int(msg.command), params)

    def _command(self, msg: Any, ch: Channel, command: int, p: Sequence[float]) -> None:
        v = self.vehicle
        if not v.for_me(msg.target_system, msg.target_component):
            return
        after: list[mav.MAVLink_message] = []
        try:
            result = self.run(command, p, after, ch)
        except (ValueError, OverflowError):  # NaN/inf where an integer is needed
            result = mav.MAV_RESULT_DENIED
        hdr = msg.get_header()
        ch.send(
            mav.MAVLink_command_ack_message(command, result, 0, 0, hdr.srcSystem, hdr.srcComponent)
        )
        for m in after:
            ch.send(m)
        v.flush_events()

    def run(self, command: int, p: Sequence[float], after: list, ch: Channel) -> int:
        """Carry out ``command`` with parameters ``p``; return its MAV_RESULT. Messages to
        send after the ACK (e.g. a requested message) are appended to ``after``."""
        v = self.vehicle
        fc, x, now = v.fc, v.physics.x, v.now_s
        if command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return mav.MAV_RESULT_DENIED
            return fc.arm_disarm(p[0] == 1.0, p[1] == FORCE_DISARM_MAGIC, now)
        if command == mav.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return mav.MAV_RESULT_UNSUPPORTED
            # Clients (MAVSDK) send NaN for parameters they leave unset: PX4 reads them as 0.
            mode = decode_custom_mode(int(p[1]), _int_or_zero(p[2]))
            if mode is None:
                return mav.MAV_RESULT_UNSUPPORTED
            return fc.set_mode(mode, x, now)
        if command == mav.MAV_CMD_NAV_LAND:
            return fc.set_mode(Mode.LAND, x, now)
        if command == mav.MAV_CMD_NAV_TAKEOFF:
            # PX4: param7 is the altitude AMSL; NaN means MIS_TAKEOFF_ALT above home.
            alt = float(p[6])
            rel = (
                float(v.params.params["MIS_TAKEOFF_ALT"])
                if math.isnan(alt)
                else alt - v.origin.alt_m
            )
            return fc.takeoff(rel, x, now)
        if command == mav.MAV_CMD_NAV_LOITER_UNLIM:
            return fc.set_mode(Mode.HOLD, x, now)
        if command == mav.MAV_CMD_DO_FLIGHTTERMINATION:
            if p[0] > 0.5:
                fc.terminated = True
                fc.events.append(Event(mav.MAV_SEVERITY_EMERGENCY, "Flight termination active"))
            return mav.MAV_RESULT_ACCEPTED
        if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self.set_interval(ch.link, int(p[0]), float(p[1]))
        if command == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = tm.STREAM_NAMES.get(int(p[0]))
            if name is None:
                return mav.MAV_RESULT_UNSUPPORTED
            sched = v.schedules[ch.link]
            after.append(mav.MAVLink_message_interval_message(int(p[0]), sched.interval_us(name)))
            return mav.MAV_RESULT_ACCEPTED
        if command == mav.MAV_CMD_REQUEST_MESSAGE:
            m = self.one_message(int(p[0]))
            if m is None:
                return mav.MAV_RESULT_UNSUPPORTED
            after.append(m)
            return mav.MAV_RESULT_ACCEPTED
        if command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after.append(autopilot_version(v.sys_id))
            return mav.MAV_RESULT_ACCEPTED
        v.counters["unhandled"] += 1
        return mav.MAV_RESULT_UNSUPPORTED

    def set_interval(self, link: Link, msg_id: int, interval_us: float) -> int:
        """SET_MESSAGE_INTERVAL on ``link``: 0 = default rate, -1 = off, else the interval."""
        v = self.vehicle
        name = tm.STREAM_NAMES.get(msg_id)
        if name is None or not math.isfinite(interval_us) or interval_us < -1:
            return mav.MAV_RESULT_DENIED if name is not None else mav.MAV_RESULT_UNSUPPORTED
        # PX4 keeps rates per link; this sets them on the link the command came in on.
        sched = v.schedules[link]
        if not sched.enabled(name):
            return mav.MAV_RESULT_DENIED  # the exact state without --truth
        if interval_us == 0:
            sched.reset(name, v.now_s)
        elif interval_us == -1:
            sched.set_interval(name, None, v.now_s)
        else:
            sched.set_interval(name, interval_us * 1e-6, v.now_s)
        return mav.MAV_RESULT_ACCEPTED

    def one_message(self, msg_id: int) -> mav.MAVLink_message | None:
        """The message REQUEST_MESSAGE asks for, or None if the vehicle has no such stream."""
        v = self.vehicle
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return autopilot_version(v.sys_id)
        name = tm.STREAM_NAMES.get(msg_id)
        if name is None or not all(sched.enabled(name) for sched in v.schedules.values()):
            return None
        return tm.BUILDERS[name](v.snapshot())

    def on_set_mode(self, msg: Any, ch: Channel) -> None:
        v = self.vehicle
        if msg.target_system not in (0, v.sys_id):
            return
        mode = None
        if msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = decode_custom_mode(
                (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            )
        result = (
            mav.MAV_RESULT_UNSUPPORTED
            if mode is None
            else v.fc.set_mode(mode, v.physics.x, v.now_s)
        )
        hdr = msg.get_header()
        ch.send(
            mav.MAVLink_command_ack_message(
                mav.MAV_CMD_DO_SET_MODE, result, 0, 0, hdr.srcSystem, hdr.srcComponent
            )
        )
        v.flush_events()
