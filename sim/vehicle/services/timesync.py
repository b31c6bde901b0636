"""TIMESYNC: answer a request (tc1 = 0) with the vehicle's clock in ns, as PX4 does."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from quadpayload.sim.vehicle.mavlink_link import Channel
from quadpayload.sim.wire.dialect import mavlink as mav

if TYPE_CHECKING:
    from quadpayload.sim.vehicle.runtime import VehicleRuntime


class TimesyncService:
    """Replies to TIMESYNC requests on the channel they came in on."""

    #: The messages it handles.
    MESSAGES: tuple[str, ...] = ("TIMESYNC",)

    def __init__(self, vehicle: VehicleRuntime) -> None:
        self.vehicle = vehicle

    def handlers(self) -> dict[str, Callable[[Any, Channel], None]]:
        return {"TIMESYNC": self.on_timesync}

    def on_timesync(self, msg: Any, ch: Channel) -> None:
        if msg.tc1 == 0:
            ch.send(mav.MAVLink_timesync_message(int(self.vehicle.now_s * 1e9), msg.ts1))
