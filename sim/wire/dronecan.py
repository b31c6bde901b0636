"""DroneCAN motor commands: the wire format both ends use (the companion and the ESCs).

The messages of the motor path: ``uavcan.equipment.esc.RawCommand`` (data type id 1030),
``uavcan.equipment.esc.Status`` (1034, one per ESC with the rotor speed) and the
``uavcan.protocol.NodeStatus`` (341) heartbeat every node must send at least once a second.
The node on top of it is :mod:`quadpayload.sim.wire.dronecan_node`; the simulated ESCs are
:mod:`quadpayload.sim.vehicle.can_esc`. Any python-can interface carries it (``virtual`` in one
process, ``qp_udp`` between processes on one machine (:mod:`quadpayload.sim.wire.can_udp`),
``socketcan`` on ``can0`` on a real airframe).

Wire format (DroneCAN v0, classic CAN, 29-bit identifiers), summarised from the specification:

- CAN id of a message transfer: ``priority << 24 | data_type_id << 8 | source_node_id``.
- Every frame ends with a tail byte: start-of-transfer 0x80, end-of-transfer 0x40, toggle
  0x20 (0 on the first frame, alternating), transfer id (5 bits, one counter per data type).
- A payload of at most 7 bytes travels in one frame. A longer one is split over frames of
  7 payload bytes (all but the last full), preceded by a CRC-16-CCITT-FALSE of the payload,
  seeded with the data type signature (little-endian, first byte on the wire).
- RawCommand is ``int14[<=20] cmd``; as the last field its length is implied by the payload
  size (tail array optimisation), so four commands take 56 bits = 7 bytes: one frame. More
  than four ESCs (a PX4 with eight outputs) make it a multi-frame transfer.
- Normalized command u in [0, 1] <-> ``cmd = round(u * 8191)``; RawCommand index n drives
  PX4 motor n + 1.

The codec below is written out by hand because dronecan's own serializer works on strings of
'0'/'1' characters and costs 70-200 us per message, too much for a 1 kHz loop; the tests check
it byte for byte against dronecan's encoder and decoder.
"""

from __future__ import annotations

import binascii
import logging
import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadpayload.firmware_params.errors import QuadPayloadError

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# Errors


class DroneCanError(QuadPayloadError):
    """Base class of the CAN motor-command path's errors."""


class CanBusConfigError(DroneCanError, ValueError):
    """The CAN bus could not be opened, or a node was configured with impossible values."""


class MotorCommandRefusedError(DroneCanError, ValueError):
    """A motor command vector was refused whole (non-finite, out of [0, 1], wrong length)."""


class MalformedTransferError(DroneCanError, ValueError):
    """A received frame or transfer breaks the DroneCAN rules; ``reason`` names the rule.

    Parameters
    ----------
    reason
        Short, stable key (e.g. ``"bad_crc"``) under which the frame is counted.
    detail
        Human-readable explanation.
    """

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


# ---------------------------------------------------------------------------------------------
# Data types


@dataclass(frozen=True)
class DataType:
    """A DroneCAN message type: full name, default data type id and 64-bit DSDL signature.

    ``crc_seed`` is the transfer CRC state after the signature (what dronecan calls
    ``base_crc``); ``max_payload_bytes`` bounds reassembly.
    """

    name: str
    dtid: int
    signature: int
    max_payload_bytes: int
    crc_seed: int = field(init=False)

    def __post_init__(self) -> None:
        seed = binascii.crc_hqx(self.signature.to_bytes(8, "little"), 0xFFFF)
        object.__setattr__(self, "crc_seed", seed)


#: ``int14[<=20] cmd``: at most 35 bytes.
RAW_COMMAND = DataType("uavcan.equipment.esc.RawCommand", 1030, 0x217F5C87D7EC951D, 35)
#: error_count u32, voltage/current/temperature f16, rpm i18, power_rating_pct u7, esc_index u5.
ESC_STATUS = DataType("uavcan.equipment.esc.Status", 1034, 0xA9AF28AEA2FBB254, 14)
#: uptime_sec u32, health u2, mode u3, sub_mode u3, vendor_specific_status_code u16.
NODE_STATUS = DataType("uavcan.protocol.NodeStatus", 341, 0x0F0868D0C1A7C6F1, 7)

#: RawCommand value of a full (u = 1) command.
RAW_COMMAND_FULL_SCALE = 8191
RAW_COMMAND_MAX_VALUES = 20

#: PX4's ESC controller publishes commands at priority 5 (0 highest, 31 lowest).
PRIORITY_COMMAND = 5
#: libuavcan's default priority, used for status messages.
PRIORITY_STATUS = 16
PRIORITY_NODE_STATUS = 20

_STATUS_WIDTHS = (32, 16, 16, 16, 18, 7, 5)
_F16_NAN = 0x7FFF  # what libuavcan and dronecan emit for NaN, so the bytes match theirs
_F16_MAX = 65504.0
_INT18_MAX = (1 << 17) - 1
RAD_S_PER_RPM = 2.0 * math.pi / 60.0


# ---------------------------------------------------------------------------------------------
# DSDL v0 bit packing


def pack_fields(fields: Iterable[tuple[int, int]]) -> bytes:
    """Serialize ``(value, bit_width)`` pairs the DroneCAN v0 way.

    Each field goes out least significant byte first, every byte most significant bit first,
    the top ``width % 8`` bits last; fields follow each other without alignment and the
    stream is padded with zero bits to whole bytes. Negative values are taken modulo
    ``2**width`` (two's complement).

    Examples
    --------
    >>> pack_fields([(0x1234, 14)]).hex()
    '3448'
    """
    acc = 0
    nbits = 0
    for value, width in fields:
        v = value & ((1 << width) - 1)
        while width >= 8:
            acc = (acc << 8) | (v & 0xFF)
            v >>= 8
            width -= 8
            nbits += 8
        if width:
            acc = (acc << width) | v
            nbits += width
    pad = -nbits % 8
    return (acc << pad).to_bytes((nbits + pad) // 8, "big")


def unpack_fields(payload: bytes, widths: Sequence[int]) -> list[int]:
    """Inverse of :func:`pack_fields`: unsigned field values of the given bit widths.

    Raises
    ------
    MalformedTransferError
        If the payload holds fewer bits than the widths need.
    """
    total = 8 * len(payload)
    if sum(widths) > total:
        raise MalformedTransferError(
            "wrong_length", f"{len(payload)} bytes cannot hold {sum(widths)} bits"
        )
    acc = int.from_bytes(payload, "big")
    pos = total
    out = []
    for width in widths:
        v = 0
        shift = 0
        while width >= 8:
            pos -= 8
            v |= ((acc >> pos) & 0xFF) << shift
            shift += 8
            width -= 8
        if width:
            pos -= width
            v |= ((acc >> pos) & ((1 << width) - 1)) << shift
        out.append(v)
    return out


def _signed(value: int, width: int) -> int:
    return value - (1 << width) if value >> (width - 1) else value


# ---------------------------------------------------------------------------------------------
# Messages


def encode_raw_command(cmd: Sequence[int]) -> bytes:
    """RawCommand payload of up to 20 int14 values (no length prefix: tail array optimisation).

    Values are saturated to [-8192, 8191], as the DSDL type says.
    """
    if len(cmd) > RAW_COMMAND_MAX_VALUES:
        raise MotorCommandRefusedError(
            f"RawCommand carries at most {RAW_COMMAND_MAX_VALUES} values, got {len(cmd)}"
        )
    return pack_fields((min(max(int(c), -8192), 8191), 14) for c in cmd)


def decode_raw_command(payload: bytes) -> list[int]:
    """The int14 values of a RawCommand payload.

    Raises
    ------
    MalformedTransferError
        If the length is not that of a whole number of values (``ceil(14 n / 8)`` bytes).
    """
    n = (8 * len(payload)) // 14
    if (14 * n + 7) // 8 != len(payload) or n > RAW_COMMAND_MAX_VALUES:
        raise MalformedTransferError(
            "wrong_length", f"{len(payload)} bytes is not a whole number of int14 values"
        )
    return [_signed(v, 14) for v in unpack_fields(payload, (14,) * n)]


def command_to_raw(u: Any, n_motors: int = 4) -> list[int]:
    """Normalized motor command (PX4 motor order) -> RawCommand values ``round(u * 8191)``.

    Raises
    ------
    MotorCommandRefusedError
        Unless ``u`` holds exactly ``n_motors`` finite numbers in [0, 1]; nothing is
        converted then.
    """
    try:
        if isinstance(u, str | bytes) or any(isinstance(x, str | bytes) for x in u):
            raise TypeError("text is not a motor command")
        values = [float(x) for x in u]
    except (TypeError, ValueError) as exc:
        raise MotorCommandRefusedError(
            f"motor command must be {n_motors} numbers in [0, 1], got {u!r}"
        ) from exc
    if len(values) != n_motors:
        raise MotorCommandRefusedError(
            f"motor command must have {n_motors} values (one per motor), got {len(values)}"
        )
    for i, x in enumerate(values):
        if not (0.0 <= x <= 1.0):  # also False for NaN
            raise MotorCommandRefusedError(
                f"motor {i + 1} command {x} is not a finite value in [0, 1]; "
                "the whole command was refused"
            )
    return [round(x * RAW_COMMAND_FULL_SCALE) for x in values]


def raw_to_command(raw: Sequence[int], n_motors: int = 4) -> np.ndarray:
    """RawCommand values -> normalized command of the first ``n_motors`` ESCs.

    Raises
    ------
    MotorCommandRefusedError
        If there are fewer than ``n_motors`` values, or any value is negative (reverse
        rotation, which this airframe cannot do).
    """
    if len(raw) < n_motors:
        raise MotorCommandRefusedError(
            f"RawCommand has {len(raw)} values, the vehicle needs {n_motors}"
        )
    if min(raw, default=0) < 0:
        raise MotorCommandRefusedError(f"RawCommand {list(raw)} asks for reverse rotation")
    return np.array(raw[:n_motors], dtype=float) / RAW_COMMAND_FULL_SCALE


@dataclass(frozen=True)
class EscStatus:
    """One ``uavcan.equipment.esc.Status`` message (unknown analog values are NaN)."""

    esc_index: int
    rpm: int
    error_count: int = 0
    voltage_v: float = math.nan
    current_a: float = math.nan
    temperature_k: float = math.nan
    power_rating_pct: int = 0

    @property
    def omega_rad_s(self) -> float:
        """Rotor speed, rad/s."""
        return self.rpm * RAD_S_PER_RPM


def _f16_bits(x: float) -> int:
    if math.isnan(x):
        return _F16_NAN
    # DSDL float16 is saturated: clamp instead of overflowing to infinity.
    return struct.unpack("<H", struct.pack("<e", min(max(x, -_F16_MAX), _F16_MAX)))[0]


def _f16_value(bits: int) -> float:
    return struct.unpack("<e", struct.pack("<H", bits))[0]


def encode_esc_status(status: EscStatus) -> bytes:
    """esc.Status payload (14 bytes); integer fields are saturated to their DSDL ranges."""
    return pack_fields(
        (
            (min(max(status.error_count, 0), 0xFFFFFFFF), 32),
            (_f16_bits(status.voltage_v), 16),
            (_f16_bits(status.current_a), 16),
            (_f16_bits(status.temperature_k), 16),
            (min(max(status.rpm, -_INT18_MAX - 1), _INT18_MAX), 18),
            (min(max(status.power_rating_pct, 0), 127), 7),
            (min(max(status.esc_index, 0), 31), 5),
        )
    )


def decode_esc_status(payload: bytes) -> EscStatus:
    """Decode an esc.Status payload (exactly 14 bytes)."""
    if len(payload) != ESC_STATUS.max_payload_bytes:
        raise MalformedTransferError("wrong_length", f"esc.Status is 14 bytes, got {len(payload)}")
    err, volt, cur, temp, rpm, power, index = unpack_fields(payload, _STATUS_WIDTHS)
    return EscStatus(
        esc_index=index,
        rpm=_signed(rpm, 18),
        error_count=err,
        voltage_v=_f16_value(volt),
        current_a=_f16_value(cur),
        temperature_k=_f16_value(temp),
        power_rating_pct=power,
    )


def encode_node_status(
    uptime_s: int, health: int = 0, mode: int = 0, sub_mode: int = 0, vendor_code: int = 0
) -> bytes:
    """NodeStatus payload (7 bytes): health 0 OK, mode 0 OPERATIONAL."""
    return pack_fields(
        ((uptime_s & 0xFFFFFFFF, 32), (health, 2), (mode, 3), (sub_mode, 3), (vendor_code, 16))
    )


# ---------------------------------------------------------------------------------------------
# Transport: CAN ids, frames, reassembly


@dataclass(frozen=True)
class CanId:
    """The fields of a DroneCAN message frame's 29-bit identifier."""

    priority: int
    dtid: int
    source_node_id: int


def message_can_id(dtid: int, source_node_id: int, priority: int) -> int:
    """29-bit CAN id of a (non-anonymous) message transfer."""
    return ((priority & 0x1F) << 24) | ((dtid & 0xFFFF) << 8) | (source_node_id & 0x7F)


def parse_can_id(can_id: int) -> CanId | None:
    """Fields of a message frame's id; None for service frames and anonymous messages."""
    if can_id & 0x80:  # service request/response
        return None
    source = can_id & 0x7F
    if source == 0:  # anonymous: only 2 bits of data type id, never a command
        return None
    return CanId((can_id >> 24) & 0x1F, (can_id >> 8) & 0xFFFF, source)


def transfer_frames(payload: bytes, data_type: DataType, transfer_id: int) -> list[bytes]:
    """Split a payload into the data fields (tail byte included) of classic CAN frames."""
    tid = transfer_id & 0x1F
    if len(payload) <= 7:
        return [bytes(payload) + bytes((0xC0 | tid,))]
    crc = binascii.crc_hqx(payload, data_type.crc_seed)
    buf = bytes((crc & 0xFF, crc >> 8)) + bytes(payload)
    frames = []
    toggle = 0
    for start in range(0, len(buf), 7):
        tail = tid | toggle
        if start == 0:
            tail |= 0x80
        if start + 7 >= len(buf):
            tail |= 0x40
        frames.append(buf[start : start + 7] + bytes((tail,)))
        toggle ^= 0x20
    return frames


@dataclass
class _Session:
    transfer_id: int
    toggle: int
    started_s: float
    buffer: bytearray


class TransferReceiver:
    """Reassembles single- and multi-frame transfers, checking tail bytes, lengths and CRCs.

    One session per CAN id (data type, source node, priority), as a transfer's frames all
    share one id. A transfer that never completes is dropped when the next one starts on
    that id (counted in ``abandoned``) or after ``timeout_s`` (see :meth:`expire`).

    Parameters
    ----------
    data_types
        The accepted types by data type id (frames of other types must be filtered first).
    timeout_s
        Longest time, s, between the first and the last frame of a transfer.
    """

    def __init__(self, data_types: Mapping[int, DataType], timeout_s: float = 0.5) -> None:
        self._types = dict(data_types)
        self.timeout_s = timeout_s
        self._sessions: dict[int, _Session] = {}
        #: Transfers dropped because a new one started on their CAN id before they ended.
        self.abandoned = 0
        # CAN id -> transfer id of a refused transfer whose remaining frames are dropped.
        self._dead: dict[int, int] = {}

    def _kill(self, can_id: int) -> None:
        self._dead[can_id] = self._sessions.pop(can_id).transfer_id

    def feed(self, can_id: int, dtid: int, data: bytes, now_s: float) -> bytes | None:
        """Take one frame; return the payload when it completes a transfer.

        Raises
        ------
        MalformedTransferError
            If the frame breaks a rule; the transfer it belonged to is discarded.
        """
        if not data:
            raise MalformedTransferError("bad_tail", "empty frame has no tail byte")
        tail = data[-1]
        start, end, toggle, tid = tail & 0x80, tail & 0x40, tail & 0x20, tail & 0x1F
        if start:
            self._dead.pop(can_id, None)
            if self._sessions.pop(can_id, None) is not None:
                self.abandoned += 1  # the previous transfer on this id never ended
            if end:
                if toggle:
                    raise MalformedTransferError("bad_tail", "toggle set on a single frame")
                return bytes(data[:-1])
            if len(data) != 8:
                raise MalformedTransferError(
                    "wrong_length", f"first frame of a multi-frame transfer has {len(data)} bytes"
                )
            if toggle:
                raise MalformedTransferError("bad_tail", "toggle set on a first frame")
            self._sessions[can_id] = _Session(tid, 0x20, now_s, bytearray(data[:-1]))
            return None
        session = self._sessions.get(can_id)
        if session is None:
            if self._dead.get(can_id) == tid:
                # The rest of a transfer already refused (and counted): drop it quietly.
                if end:
                    del self._dead[can_id]
                return None
            raise MalformedTransferError("bad_tail", "continuation frame without a first frame")
        if tid != session.transfer_id or toggle != session.toggle:
            self._kill(can_id)
            raise MalformedTransferError("bad_tail", "transfer id or toggle out of sequence")
        if now_s - session.started_s > self.timeout_s:
            self._kill(can_id)
            raise MalformedTransferError("truncated", "multi-frame transfer timed out")
        if not end and len(data) != 8:
            self._kill(can_id)
            raise MalformedTransferError(
                "wrong_length", f"middle frame of a multi-frame transfer has {len(data)} bytes"
            )
        session.buffer += data[:-1]
        data_type = self._types[dtid]
        if len(session.buffer) > data_type.max_payload_bytes + 2:
            self._kill(can_id)
            raise MalformedTransferError(
                "wrong_length", f"{data_type.name} longer than {data_type.max_payload_bytes} bytes"
            )
        if not end:
            session.toggle ^= 0x20
            return None
        del self._sessions[can_id]
        buf = session.buffer
        if len(buf) < 3:
            raise MalformedTransferError("wrong_length", "multi-frame transfer without payload")
        payload = bytes(buf[2:])
        if binascii.crc_hqx(payload, data_type.crc_seed) != buf[0] | (buf[1] << 8):
            raise MalformedTransferError("bad_crc", f"{data_type.name} transfer CRC mismatch")
        return payload

    def expire(self, now_s: float) -> int:
        """Drop transfers older than the timeout; return how many were dropped."""
        stale = [k for k, s in self._sessions.items() if now_s - s.started_s > self.timeout_s]
        for key in stale:
            self._kill(key)
        return len(stale)

    @property
    def pending(self) -> int:
        """Transfers started and not yet complete."""
        return len(self._sessions)
