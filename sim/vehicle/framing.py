"""MAVLink 2 framing of pymavlink's messages without pymavlink's per-packet Python work.

pymavlink's ``msg.pack(mav)`` builds a header object, a bytearray, a CRC object and a
struct per packet, for every channel a stream goes to: about 5 us for ATTITUDE and 11 us for
ODOMETRY here, most of a lockstep step's telemetry. :func:`frame` gives the same bytes for
an unsigned MAVLink 2 packet from the message class's own ``unpacker`` (its wire layout)
and ``crc_extra``: the payload is packed once per message and kept on it, so a message
broadcast to several channels costs one header and one CRC per channel (fastcrc's, as
pymavlink uses).

Signed packets, messages with character fields (their encoding is pymavlink's business),
classes not the dialect's own (a subclass may pack differently) and an install without
fastcrc go through ``msg.pack``. tests/test_framing.py checks the bytes
against pymavlink's for every stream the vehicle sends.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable
from typing import Any

from quadpayload.sim.wire.dialect import mavlink as mav

_crc16 = getattr(mav, "mcrf4xx", None)
_CRC = struct.Struct("<H")
#: Class -> its payload packer (None: the class goes through pymavlink's pack).
_PACKERS: dict[type, Callable[[Any], bytes] | None] = {}


def _packer_for(cls: type) -> Callable[[Any], bytes] | None:
    """The payload packer of a message class (wire order, arrays flattened), or None."""
    if _crc16 is None or mav.WIRE_PROTOCOL_VERSION != "2.0":
        return None
    if mav.mavlink_map.get(getattr(cls, "id", None)) is not cls:
        return None  # a subclass with its own pack (PARAM_VALUE's exact bytes): pymavlink's
    names = list(cls.ordered_fieldnames)
    types = [cls.fieldtypes[cls.fieldnames.index(n)] for n in names]
    if not names or any(t.startswith("char") for t in types):
        return None
    unpacker = cls.unpacker
    get = operator.attrgetter(*names)
    arrays = [(i, n) for i, n in enumerate(cls.array_lengths) if n]
    if len(names) == 1:
        if arrays:
            return lambda msg: unpacker.pack(*get(msg)[: arrays[0][1]])
        return lambda msg: unpacker.pack(get(msg))
    if not arrays:
        return lambda msg: unpacker.pack(*get(msg))

    def pack_with_arrays(msg: Any) -> bytes:
        values = get(msg)
        flat: list = []
        start = 0
        for i, n in arrays:
            flat.extend(values[start:i])
            flat.extend(values[i][:n])
            start = i + 1
        flat.extend(values[start:])
        return unpacker.pack(*flat)

    return pack_with_arrays


def payload(msg: Any) -> bytes | None:
    """The trimmed MAVLink 2 payload of ``msg`` (packed once, then kept on it), or None when
    the message must go through pymavlink's ``pack``."""
    p = msg.__dict__.get("_qp_payload")
    if p is not None:
        return p
    cls = type(msg)
    packer = _PACKERS.get(cls, _PACKERS)
    if packer is _PACKERS:
        packer = _PACKERS[cls] = _packer_for(cls)
    if packer is None:
        return None
    full = packer(msg)
    # MAVLink 2 drops trailing zero bytes of the payload, keeping at least one.
    p = full.rstrip(b"\x00") or full[:1]
    msg._qp_payload = p
    return p


def frame(msg: Any, enc: Any) -> bytes:
    """The packet ``msg.pack(enc)`` gives (``enc``'s sequence number and source ids), without
    advancing ``enc.seq``; unsigned MAVLink 2 packets are framed here, others by pymavlink."""
    if enc.signing.sign_outgoing:
        return msg.pack(enc)
    p = payload(msg)
    if p is None:
        return msg.pack(enc)
    cls = type(msg)
    mid = cls.id
    body = bytes(
        (253, len(p), 0, 0, enc.seq, enc.srcSystem, enc.srcComponent,
         mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16)
    ) + p  # fmt: skip
    crc = _crc16(body[1:] + bytes((cls.crc_extra,)), 0xFFFF)
    return body + _CRC.pack(crc)
