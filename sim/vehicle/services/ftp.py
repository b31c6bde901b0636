"""MAVFTP: not offered. Every request is NAKed at once, so clients fall back quickly
(MAVProxy fetches parameters over MAVFTP first; silence costs it about 11 s)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from quadpayload.sim.vehicle.mavlink_link import Channel
from quadpayload.sim.wire.dialect import mavlink as mav

if TYPE_CHECKING:
    from quadpayload.sim.vehicle.runtime import VehicleRuntime

#: MAVFTP opcode of a NAK and the error code "unknown command".
FTP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 9


def ftp_nak_payload(request: bytes) -> bytes:
    """The 251-byte FILE_TRANSFER_PROTOCOL payload that NAKs ``request`` (kErrUnknownCommand)."""
    seq = int.from_bytes(request[0:2], "little")
    session, opcode = request[2], request[3]
    nak = bytearray(251)
    nak[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
    nak[2] = session
    nak[3] = FTP_NAK
    nak[4] = 1  # data size
    nak[5] = opcode  # the request being answered
    nak[12] = FTP_ERR_UNKNOWN_COMMAND
    return bytes(nak)


class FtpService:
    """NAKs every MAVFTP request addressed to the vehicle."""

    #: The messages it handles.
    MESSAGES: tuple[str, ...] = ("FILE_TRANSFER_PROTOCOL",)

    def __init__(self, vehicle: VehicleRuntime) -> None:
        self.vehicle = vehicle

    def handlers(self) -> dict[str, Callable[[Any, Channel], None]]:
        return {"FILE_TRANSFER_PROTOCOL": self.on_request}

    def on_request(self, msg: Any, ch: Channel) -> None:
        if not self.vehicle.for_me(msg.target_system, msg.target_component):
            return
        hdr = msg.get_header()
        ch.send(
            mav.MAVLink_file_transfer_protocol_message(
                0, hdr.srcSystem, hdr.srcComponent, list(ftp_nak_payload(bytes(msg.payload)))
            )
        )
