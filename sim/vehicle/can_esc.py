"""DroneCAN motor commands on a CAN bus: the ESC (vehicle) end, and the wire format both ends use.

The simulated vehicle can take its motor commands from a CAN bus, as a DroneCAN node that
plays the four ESCs: it receives ``uavcan.equipment.esc.RawCommand`` (data type id 1030) and
publishes one ``uavcan.equipment.esc.Status`` (1034) per ESC with the rotor speed, plus the
``uavcan.protocol.NodeStatus`` (341) heartbeat every node must send at least once a second.
Any python-can interface carries it (``virtual`` in one process, ``qp_udp`` between
processes on one machine (:mod:`quadpayload.sim.wire.can_udp`), ``socketcan`` on ``can0`` on a real airframe).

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
import time
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadpayload.firmware_params.errors import QuadPayloadError

logger = logging.getLogger(__name__)

__all__ = [
    "ESC_STATUS",
    "NODE_STATUS",
    "RAW_COMMAND",
    "RAW_COMMAND_FULL_SCALE",
    "CanBusConfigError",
    "CanId",
    "DataType",
    "DroneCanError",
    "DroneCanNode",
    "EscBus",
    "EscStatus",
    "MalformedTransferError",
    "MotorCommandRefusedError",
    "TransferReceiver",
    "command_to_raw",
    "decode_esc_status",
    "decode_raw_command",
    "encode_esc_status",
    "encode_node_status",
    "encode_raw_command",
    "message_can_id",
    "pack_fields",
    "parse_can_id",
    "raw_to_command",
    "check_node_id",
    "transfer_frames",
    "unpack_fields",
]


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
_RAD_S_PER_RPM = 2.0 * math.pi / 60.0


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
        return self.rpm * _RAD_S_PER_RPM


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


# ---------------------------------------------------------------------------------------------
# A minimal DroneCAN node over python-can


def check_node_id(node_id: int, what: str) -> int:
    """Return ``node_id`` as an int if it is a valid DroneCAN node id (1..127), else raise.

    ``what`` names the argument in the message (e.g. ``"esc_node_id"``).
    """
    if isinstance(node_id, bool) or not isinstance(node_id, int | np.integer):
        raise CanBusConfigError(f"{what} must be an integer 1..127, got {node_id!r}")
    if not 1 <= node_id <= 127:
        raise CanBusConfigError(f"{what} must be 1..127 (0 is anonymous), got {node_id}")
    return int(node_id)


def open_bus(interface: str, channel: Any, **bus_kwargs: Any):
    """Open a python-can bus, turning python-can's many failure modes into one clear error."""
    import can

    if interface == "virtual":
        # A bounded queue keeps a receiver that stops polling from growing without limit.
        bus_kwargs.setdefault("rx_queue_size", 4096)
    try:
        return can.Bus(interface=interface, channel=channel, **bus_kwargs)
    except (can.CanError, ValueError, OSError, ImportError, NotImplementedError) as exc:
        raise CanBusConfigError(
            f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}; check the "
            "interface/channel (python-can names, e.g. 'socketcan'/'vcan0' or 'virtual'/'qp0')"
        ) from exc


class DroneCanNode:
    """A DroneCAN node reduced to what the motor path needs: broadcast and non-blocking receive.

    Parameters
    ----------
    interface, channel
        python-can interface name and channel.
    node_id
        This node's id, 1..127.
    accept
        Data types this node receives; frames of other types are counted in ``ignored``.
    bus
        An already open python-can bus to use instead (not closed by :meth:`close`).
    rx_budget_s
        Longest time, s, one receive pass may take; frames left over wait for the next.
    transfer_timeout_s
        Longest time, s, a multi-frame transfer may take.
    node_status_period_s
        NodeStatus period, s (DroneCAN wants at most 1 s); None to send none.
    bus_kwargs
        Further python-can arguments (e.g. ``bitrate``).

    Attributes
    ----------
    errors
        Frames or transfers refused: malformed (bad tail byte, wrong length, truncated, bad
        CRC), error frames, or decoded values refused.
    error_counts
        ``errors`` split by reason.
    ignored
        Well-formed frames not addressed to this node's purpose (other data types, services,
        anonymous or 11-bit frames): a shared bus carries them normally.
    tx_errors
        Frames python-can could not send (bus full or down).
    rx_errors
        Receive calls python-can failed (interface down); logged as warnings.
    """

    def __init__(
        self,
        interface: str,
        channel: Any,
        node_id: int,
        accept: Iterable[DataType],
        *,
        bus: Any = None,
        rx_budget_s: float = 5e-4,
        transfer_timeout_s: float = 0.5,
        node_status_period_s: float | None = 1.0,
        **bus_kwargs: Any,
    ) -> None:
        self.node_id = check_node_id(node_id, "node_id")
        if not (math.isfinite(rx_budget_s) and rx_budget_s > 0):
            raise CanBusConfigError(f"rx_budget_s must be positive, got {rx_budget_s}")
        self._owns_bus = bus is None
        self._bus = open_bus(interface, channel, **bus_kwargs) if bus is None else bus
        self.interface = interface
        self.channel = channel
        self._accept = {dt.dtid: dt for dt in accept}
        self._rx = TransferReceiver(self._accept, timeout_s=transfer_timeout_s)
        self._rx_budget_s = rx_budget_s
        self._tid: dict[int, int] = {}
        self._started_s = time.monotonic()
        self._node_status_period_s = node_status_period_s
        self._next_node_status_s = self._started_s
        self._closed = False
        self.errors = 0
        self.error_counts: Counter[str] = Counter()
        self.ignored = 0
        self.tx_errors = 0
        self.rx_errors = 0

    @property
    def bus(self) -> Any:
        """The python-can bus this node uses (e.g. for an interface's own counters)."""
        return self._bus

    def fileno(self) -> int | None:
        """A descriptor that is readable when frames wait, to ``select`` on together with
        other inputs; None if the interface has none (python-can's ``virtual``): poll then."""
        try:
            fd = self._bus.fileno()
        except (NotImplementedError, AttributeError, OSError, ValueError):
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None

    # -- sending

    def broadcast(self, data_type: DataType, payload: bytes, priority: int) -> bool:
        """Send one message transfer; False (and counted in ``tx_errors``) if a frame failed."""
        import can

        tid = self._tid.get(data_type.dtid, 0)
        self._tid[data_type.dtid] = (tid + 1) & 0x1F
        can_id = message_can_id(data_type.dtid, self.node_id, priority)
        for data in transfer_frames(payload, data_type, tid):
            msg = can.Message(arbitration_id=can_id, is_extended_id=True, data=data, check=False)
            try:
                # timeout 0: a full queue must not block the control loop; count it instead.
                self._bus.send(msg, timeout=0.0)
            except can.CanError as exc:
                self.tx_errors += 1
                logger.debug("CAN send failed: %s", exc)
                return False
        return True

    def _maybe_node_status(self, now_s: float) -> None:
        if self._node_status_period_s is None or now_s < self._next_node_status_s:
            return
        self._next_node_status_s = now_s + self._node_status_period_s
        uptime = int(now_s - self._started_s)
        self.broadcast(NODE_STATUS, encode_node_status(uptime), PRIORITY_NODE_STATUS)

    # -- receiving

    def _refuse(self, reason: str, detail: str) -> None:
        self.errors += 1
        self.error_counts[reason] += 1
        logger.debug("refused CAN input (%s): %s", reason, detail)

    def _receive(self) -> list[tuple[CanId, bytes]]:
        """Drain the bus within the time budget; return complete transfers of accepted types."""
        import can

        self._check_open()
        out: list[tuple[CanId, bytes]] = []
        recv = self._bus.recv
        t0 = time.monotonic()
        now = t0
        while now - t0 < self._rx_budget_s:
            try:
                msg = recv(timeout=0.0)
            except can.CanError as exc:
                # A failing interface must not take the caller's loop down; say so and go on.
                self.rx_errors += 1
                logger.warning("CAN receive failed on %r: %s", self.channel, exc)
                break
            if msg is None:
                break
            now = time.monotonic()
            if msg.is_error_frame:
                self._refuse("error_frame", "CAN error frame")
                continue
            if not msg.is_extended_id:
                self.ignored += 1  # 11-bit ids are not DroneCAN
                continue
            if msg.is_remote_frame or msg.is_fd:
                self._refuse("unsupported_frame", "remote or CAN FD frame")
                continue
            cid = parse_can_id(msg.arbitration_id)
            if cid is None or cid.dtid not in self._accept:
                self.ignored += 1
                continue
            try:
                payload = self._rx.feed(msg.arbitration_id, cid.dtid, msg.data, now)
            except MalformedTransferError as exc:
                self._refuse(exc.reason, str(exc))
                continue
            finally:
                if self._rx.abandoned:
                    for _ in range(self._rx.abandoned):
                        self._refuse("truncated", "multi-frame transfer cut short by a new one")
                    self._rx.abandoned = 0
            if payload is not None:
                out.append((cid, payload))
        if self._rx.pending:
            for _ in range(self._rx.expire(now)):
                self._refuse("truncated", "multi-frame transfer timed out")
        self._maybe_node_status(now)
        return out

    # -- lifetime

    def _check_open(self) -> None:
        if self._closed:
            raise DroneCanError(f"{type(self).__name__} on {self.channel!r} is closed")

    def close(self) -> None:
        """Release the bus (if this node opened it). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._owns_bus:
            self._bus.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# The ESC end


class EscBus(DroneCanNode):
    """The vehicle's ESCs on a CAN bus: RawCommand in, esc.Status out.

    Parameters
    ----------
    interface, channel
        python-can interface and channel, e.g. ``"virtual", "qp0"`` or ``"socketcan", "vcan0"``.
    node_id
        This ESC node's id, 1..127.
    n_escs
        ESCs played by this node (ESC index n = PX4 motor n + 1).
    command_node_id
        If given, only RawCommands from this node are taken; others are refused and counted
        (two controllers on one bus must not take turns at the motors).
    kwargs
        See :class:`DroneCanNode`.

    Examples
    --------
    >>> bus = EscBus("virtual", "doctest-esc", node_id=20)
    >>> bus.poll()
    []
    >>> bus.close()
    """

    def __init__(
        self,
        interface: str = "virtual",
        channel: Any = "qp0",
        node_id: int = 20,
        *,
        n_escs: int = 4,
        command_node_id: int | None = None,
        **kwargs: Any,
    ) -> None:
        if not 1 <= n_escs <= RAW_COMMAND_MAX_VALUES:
            raise CanBusConfigError(f"n_escs must be 1..{RAW_COMMAND_MAX_VALUES}, got {n_escs}")
        self.n_escs = n_escs
        self.command_node_id = (
            None if command_node_id is None else check_node_id(command_node_id, "command_node_id")
        )
        super().__init__(interface, channel, node_id, (RAW_COMMAND,), **kwargs)
        self.commands_received = 0
        self.last_command: np.ndarray | None = None

    def poll(self) -> list[np.ndarray]:
        """Motor commands received since the last call, oldest first (never blocks).

        Each is an ``np.ndarray`` of ``n_escs`` normalized values in [0, 1], PX4 motor order.
        Malformed frames and refused commands are counted in ``errors`` and left out.
        """
        commands = []
        for cid, payload in self._receive():
            if self.command_node_id is not None and cid.source_node_id != self.command_node_id:
                self._refuse("foreign_node", f"RawCommand from node {cid.source_node_id}")
                continue
            try:
                u = raw_to_command(decode_raw_command(payload), self.n_escs)
            except MalformedTransferError as exc:
                self._refuse(exc.reason, str(exc))
                continue
            except MotorCommandRefusedError as exc:
                self._refuse("refused_value", str(exc))
                continue
            commands.append(u)
        if commands:
            self.commands_received += len(commands)
            self.last_command = commands[-1]
        return commands

    def publish_status(
        self,
        omega_rad_s: Any,
        *,
        voltage_v: float = math.nan,
        current_a: Any = None,
        temperature_k: float = math.nan,
    ) -> bool:
        """Publish one esc.Status per ESC (esc_index n = PX4 motor n + 1).

        Parameters
        ----------
        omega_rad_s
            Rotor speeds, rad/s, PX4 motor order; sent as rpm.
        voltage_v, temperature_k
            Supply voltage, V, and temperature, K (NaN: unknown).
        current_a
            Per-ESC current, A, or None (unknown).

        Returns
        -------
        bool
            False if a frame could not be sent (counted in ``tx_errors``).
        """
        self._check_open()
        omega = np.asarray(omega_rad_s, dtype=float)
        if omega.shape != (self.n_escs,) or not np.all(np.isfinite(omega)):
            raise DroneCanError(
                f"publish_status needs {self.n_escs} finite rotor speeds in rad/s, got {omega!r}"
            )
        current = (
            np.full(self.n_escs, math.nan) if current_a is None else np.asarray(current_a, float)
        )
        if current.shape != (self.n_escs,):
            raise DroneCanError(f"current_a needs {self.n_escs} values (A), got {current_a!r}")
        demand = self.last_command if self.last_command is not None else np.zeros(self.n_escs)
        ok = True
        for n in range(self.n_escs):
            status = EscStatus(
                esc_index=n,
                rpm=round(float(omega[n]) / _RAD_S_PER_RPM),
                error_count=self.errors,
                voltage_v=voltage_v,
                current_a=float(current[n]),
                temperature_k=temperature_k,
                power_rating_pct=round(100.0 * float(demand[n])),
            )
            ok &= self.broadcast(ESC_STATUS, encode_esc_status(status), PRIORITY_STATUS)
        self._maybe_node_status(time.monotonic())
        return ok
