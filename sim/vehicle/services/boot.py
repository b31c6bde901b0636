"""The vehicle while its physics starts: PX4's MAV_STATE_BOOT.

On a fresh install the physics kernels compile for 15-30 s (numba, cached on disk after).
The vehicle does not keep ground stations waiting meanwhile: from its first second it sends
HEARTBEAT with system_status MAV_STATE_BOOT, serves the parameter list and reads, TIMESYNC and
the MAVFTP NAK, and answers AUTOPILOT_VERSION, as a booting PX4 does. Whatever needs the
physics is refused until it is ready: commands (arming, modes, takeoff) with
MAV_RESULT_TEMPORARILY_REJECTED and a STATUSTEXT saying why, parameter changes with the
unchanged value and a STATUSTEXT; motor commands are dropped. Then the vehicle reports
STANDBY (or ACTIVE for a hover spawn) and runs as usual.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from quadpayload.sim.vehicle.flight_controller import Mode
from quadpayload.sim.vehicle.mavlink_link import Channel
from quadpayload.sim.vehicle.param_server import param_id_text
from quadpayload.sim.vehicle.services.commands import autopilot_version
from quadpayload.sim.vehicle.services.params import param_value_message
from quadpayload.sim.wire.dialect import mavlink as mav

if TYPE_CHECKING:
    from quadpayload.sim.vehicle.runtime import VehicleRuntime

log = logging.getLogger(__name__)

#: While the physics starts, the loop looks this often whether it is ready, s (it is a
#: thread's event, which no socket wait can wake on).
POLL_S = 0.02

#: Messages the other services answer while booting (they need no physics).
SERVED_WHILE_BOOTING: tuple[str, ...] = (
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "TIMESYNC",
    "FILE_TRANSFER_PROTOCOL",
)
#: What a refused command's STATUSTEXT says (PX4's "Arming denied" wording for arming).
ARMING_DENIED_TEXT = "Arming denied: vehicle starting, physics not ready yet"
BUSY_TEXT = "Command refused: vehicle starting, physics not ready yet"
PARAM_REFUSED_TEXT = "Param refused: vehicle starting, physics not ready yet"


def boot_heartbeat() -> mav.MAVLink_message:
    """HEARTBEAT of a booting PX4 quadrotor: disarmed, Hold's custom mode, MAV_STATE_BOOT."""
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR,
        mav.MAV_AUTOPILOT_PX4,
        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        Mode.HOLD.custom_mode,
        mav.MAV_STATE_BOOT,
        3,
    )


class BootService:
    """Commands, SET_MODE and PARAM_SET while the physics starts (see the module docstring)."""

    #: The messages it handles (in place of the command and parameter-set services).
    MESSAGES: tuple[str, ...] = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET")

    def __init__(self, vehicle: VehicleRuntime) -> None:
        self.vehicle = vehicle

    def handlers(self) -> dict[str, Callable[[Any, Channel], None]]:
        return {
            "COMMAND_LONG": self.on_command,
            "COMMAND_INT": self.on_command,
            "SET_MODE": self.on_set_mode,
            "PARAM_SET": self.on_param_set,
        }

    def on_command(self, msg: Any, ch: Channel) -> None:
        v = self.vehicle
        if not v.for_me(msg.target_system, msg.target_component):
            return
        command = int(msg.command)
        after: list[mav.MAVLink_message] = []
        wants_version = command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or (
            command == mav.MAV_CMD_REQUEST_MESSAGE
            and msg.param1 == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        )
        if wants_version:
            result = mav.MAV_RESULT_ACCEPTED
            after.append(autopilot_version(v.sys_id))
        else:
            result = mav.MAV_RESULT_TEMPORARILY_REJECTED
            arming = command == mav.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1.0
            v.say(mav.MAV_SEVERITY_CRITICAL if arming else mav.MAV_SEVERITY_WARNING,
                  ARMING_DENIED_TEXT if arming else BUSY_TEXT)  # fmt: skip
        self._ack(msg, ch, command, result)
        for m in after:
            ch.send(m)
        v.flush_events()

    def on_set_mode(self, msg: Any, ch: Channel) -> None:
        v = self.vehicle
        if msg.target_system not in (0, v.sys_id):
            return
        v.say(mav.MAV_SEVERITY_WARNING, BUSY_TEXT)
        self._ack(msg, ch, mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_TEMPORARILY_REJECTED)
        v.flush_events()

    def on_param_set(self, msg: Any, ch: Channel) -> None:
        # A physics parameter would be validated against the model, which is not ready; PX4
        # answers a refused set with the unchanged value.
        v = self.vehicle
        if not v.for_me(msg.target_system, msg.target_component):
            return
        name = param_id_text(msg.param_id)
        if name in v.params.names:
            ch.send(param_value_message(v.params.reply_for(name)))
        v.say(mav.MAV_SEVERITY_WARNING, PARAM_REFUSED_TEXT)
        v.flush_events()

    @staticmethod
    def _ack(msg: Any, ch: Channel, command: int, result: int) -> None:
        hdr = msg.get_header()
        ch.send(mav.MAVLink_command_ack_message(command, result, 0, 0, hdr.srcSystem,
                                                hdr.srcComponent))  # fmt: skip


def serve_until_ready(vehicle: VehicleRuntime) -> None:
    """Answer as a booting PX4 until ``vehicle.ready`` (or its stop): HEARTBEAT with
    MAV_STATE_BOOT every second, the services of :data:`SERVED_WHILE_BOOTING`, commands and
    parameter sets refused (:class:`BootService`); anything else, motor commands and the CAN
    bus included, dropped.

    Raises
    ------
    BaseException
        Whatever building the physics raised in its thread.
    """
    v = vehicle
    handlers = {n: h for n, h in v._handlers.items() if n in SERVED_WHILE_BOOTING}
    handlers.update(BootService(v).handlers())
    next_heartbeat = time.monotonic()
    while not v.ready.is_set() and not v._stop.is_set():
        if v._physics_error is not None:
            raise v._physics_error
        now = time.monotonic()
        if now >= next_heartbeat:
            v.links.broadcast(boot_heartbeat())
            next_heartbeat = now + 1.0
        v.links.flush()
        v.links.wait(min(next_heartbeat - now, POLL_S))
        for msg, ch in v.links.poll():
            handler = handlers.get(msg.get_type())
            if handler is not None:
                handler(msg, ch)
        if v.can is not None:
            v.can.poll()
        v.flush_events()
    v.links.flush()
    if v.ready.is_set():
        log.info("physics ready %.1f s after start", v.physics_ready_s)
