"""Parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET -> PARAM_VALUE."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from quadpayload.sim.vehicle.mavlink_link import Channel
from quadpayload.sim.vehicle.param_server import ParamRefused, param_id_text
from quadpayload.sim.wire.dialect import mavlink as mav

if TYPE_CHECKING:
    from quadpayload.sim.vehicle.runtime import VehicleRuntime


def param_value_message(r: Any) -> mav.MAVLink_message:
    """PARAM_VALUE of a :class:`quadpayload.sim.vehicle.param_server` reply."""
    return mav.MAVLink_param_value_message(r.name.encode(), r.wire_value, r.ptype, r.count, r.index)


class ParamService:
    """The parameter protocol over the vehicle's :class:`ParamServer` (PX4's semantics: a
    change is announced on every link; a refused set answers with the unchanged value)."""

    #: The messages it handles.
    MESSAGES: tuple[str, ...] = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")

    def __init__(self, vehicle: VehicleRuntime) -> None:
        self.vehicle = vehicle

    def handlers(self) -> dict[str, Callable[[Any, Channel], None]]:
        return {
            "PARAM_REQUEST_LIST": self.on_request_list,
            "PARAM_REQUEST_READ": self.on_request_read,
            "PARAM_SET": self.on_set,
        }

    def on_request_list(self, msg: Any, ch: Channel) -> None:
        v = self.vehicle
        if not v.for_me(msg.target_system, msg.target_component):
            return
        for r in v.params.all_replies():
            ch.send(param_value_message(r))

    def on_request_read(self, msg: Any, ch: Channel) -> None:
        v = self.vehicle
        if not v.for_me(msg.target_system, msg.target_component):
            return
        r = v.params.read(param_id_text(msg.param_id), int(msg.param_index))
        if r is not None:
            ch.send(param_value_message(r))

    def on_set(self, msg: Any, ch: Channel) -> None:
        v = self.vehicle
        if not v.for_me(msg.target_system, msg.target_component):
            return
        name = param_id_text(msg.param_id)
        try:
            reply = v.params.set(name, float(msg.param_value), int(msg.param_type))
        except ParamRefused as exc:
            if name in v.params.names:
                ch.send(param_value_message(v.params.reply_for(name)))
            v.say(mav.MAV_SEVERITY_WARNING, f"Param refused: {exc}")
            v.flush_events()
            return
        out = param_value_message(reply)
        for link in v.links.links:  # PX4 announces a change on every link
            link.broadcast(out)
