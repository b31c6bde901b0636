"""A python-can interface that carries CAN frames between processes over loopback UDP.

python-can's ``virtual`` bus joins buses inside one process only, ``udp_multicast`` needs
multicast, and a SocketCAN ``vcan`` needs a kernel module and root. This interface needs
none of them: every participant binds one UDP port of a small port range on a loopback
address and sends each frame, as one datagram, to every other port of the range. It is
registered as the python-can interface ``qp_udp`` (entry point in ``pyproject.toml``), so
anything that opens its bus with ``can.Bus(interface=..., channel=...)`` uses it unchanged:
``EscBus``, ``CanMotorOutput``, dronecan's python-can driver, ``python -m can.viewer``.

Channel syntax (the same string in every participant)::

    [HOST:]FIRST[-LAST]

``FIRST-LAST`` is the shared port range, one port per participant; ``FIRST`` alone means
``FIRST-(FIRST+3)``, room for four. HOST defaults to 127.0.0.1 and must be a loopback address
(127.0.0.0/8, ``localhost`` or ``[::1]``): any other is refused. Examples: ``15000``,
``15000-15001``, ``127.0.0.1:15000-15007``, ``[::1]:15000``. Each bus takes the first free
port of the range (the kernel arbitrates: UDP ports are bound exclusively), so processes can
start in any order; when every port is taken, the bus refuses to open.

Datagram (network byte order)::

    0x51 | flags u8 | arbitration_id u32 | length u8 | data[length]

flags: 0x01 extended id, 0x02 remote, 0x04 error frame, 0x08 CAN FD, 0x10 bit rate switch,
0x20 error state indicator; the other bits are zero. ``length`` is the data length in bytes
(for a remote frame the requested DLC, and no data follows). A datagram that breaks any rule
(wrong magic, reserved flags, impossible flag combinations, an id too wide for its format, a
length that is not a valid CAN/CAN FD length or disagrees with the datagram's size) or that
comes from outside the channel's range is refused and counted in ``malformed`` /
``malformed_counts``, never delivered. Datagrams the kernel dropped because the receive
buffer was full are counted in ``dropped`` (Linux; the kernel reports them with the next
datagram it queues).

Like a real bus, and unlike ``virtual``, a participant that stops reading cannot block the
others: its kernel buffer fills and the excess is dropped (and counted there). Frames from
one sender arrive in the order sent; there is no arbitration between senders. The receive
timestamp is the local wall-clock time of arrival.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import logging
import select
import socket
import struct
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import can
from can import BusABC, BusState, CanProtocol, Message

from quadpayload.firmware_params.errors import QuadPayloadError

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_CHANNEL",
    "DEFAULT_PARTICIPANTS",
    "UdpChannel",
    "UdpLoopbackBus",
    "UdpLoopbackConfigError",
    "UdpLoopbackError",
    "decode_frame",
    "encode_frame",
    "parse_channel",
]

#: Channel used when none is given.
DEFAULT_CHANNEL = "127.0.0.1:15000-15003"
#: Ports in a range given as a single port.
DEFAULT_PARTICIPANTS = 4
#: Largest range: every frame is one datagram per other port, so the fan-out stays bounded.
MAX_PARTICIPANTS = 64

MAGIC = 0x51
_HEADER = struct.Struct("!BBIB")
HEADER_BYTES = _HEADER.size

FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
FLAG_FD = 0x08
FLAG_BRS = 0x10
FLAG_ESI = 0x20
_KNOWN_FLAGS = 0x3F

_FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
_MAX_DATAGRAM = HEADER_BYTES + 64
#: Receive buffer asked for, bytes (the kernel caps it at net.core.rmem_max): with the kernel's
#: per-datagram overhead of about 1 kB, 4 MiB holds a few thousand frames.
DEFAULT_RCVBUF_BYTES = 4 << 20
#: Most datagrams one receive call reads while skipping refused ones, so that a flood of
#: garbage cannot hold a ``timeout=0`` caller.
_MAX_SKIPPED_PER_CALL = 1000
# Linux: ancillary data with the count of datagrams dropped for a full receive buffer.
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)


class UdpLoopbackError(QuadPayloadError, can.CanOperationError):
    """A frame could not be sent or received on a ``qp_udp`` bus (also a python-can error)."""


class UdpLoopbackConfigError(QuadPayloadError, can.CanInitializationError, ValueError):
    """A ``qp_udp`` channel string is malformed, names a non-loopback host, or has no free port."""


# ---------------------------------------------------------------------------------------------
# Channel


@dataclass(frozen=True)
class UdpChannel:
    """A parsed ``qp_udp`` channel: a loopback host and an inclusive port range.

    Attributes
    ----------
    host
        Loopback IP address (IPv4 in 127.0.0.0/8, or ``::1``).
    first_port, last_port
        The shared port range, inclusive.
    """

    host: str
    first_port: int
    last_port: int

    @property
    def family(self) -> int:
        return socket.AF_INET6 if ":" in self.host else socket.AF_INET

    @property
    def ports(self) -> range:
        return range(self.first_port, self.last_port + 1)

    def __str__(self) -> str:
        host = f"[{self.host}]" if self.family == socket.AF_INET6 else self.host
        return f"{host}:{self.first_port}-{self.last_port}"


def _loopback_host(text: str, channel: Any) -> str:
    if text.lower() == "localhost":
        return "127.0.0.1"  # not resolved: a resolver could answer with a routable address
    try:
        addr = ipaddress.ip_address(text)
    except ValueError:
        addr = None
    if addr is None or not addr.is_loopback:
        raise UdpLoopbackConfigError(
            f"qp_udp channel {channel!r}: host {text!r} is not a loopback address; this interface "
            "only carries CAN frames on 127.0.0.0/8 or [::1] (e.g. '127.0.0.1:15000'), or "
            "leave the host out"
        )
    return str(addr)


def _port(text: str, channel: Any) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 65535:
        raise UdpLoopbackConfigError(
            f"qp_udp channel {channel!r}: {text!r} is not a UDP port 1..65535; "
            "write [HOST:]FIRST[-LAST], e.g. '15000' or '127.0.0.1:15000-15003'"
        )
    return int(text)


def parse_channel(channel: Any) -> UdpChannel:
    """Parse ``[HOST:]FIRST[-LAST]`` (or a bare port number) into a :class:`UdpChannel`.

    Raises
    ------
    UdpLoopbackConfigError
        If the text is malformed, the host is not a loopback address, or the range has fewer
        than 2 or more than ``MAX_PARTICIPANTS`` ports.

    Examples
    --------
    >>> str(parse_channel("15000"))
    '127.0.0.1:15000-15003'
    >>> str(parse_channel("[::1]:16000-16001"))
    '[::1]:16000-16001'
    """
    if isinstance(channel, bool) or not isinstance(channel, int | str):
        raise UdpLoopbackConfigError(
            f"qp_udp channel must be text like '15000' or '127.0.0.1:15000-15003', got {channel!r}"
        )
    text = str(channel).strip()
    host = "127.0.0.1"
    if text.startswith("["):
        end = text.find("]:")
        if end < 0:
            raise UdpLoopbackConfigError(
                f"qp_udp channel {channel!r}: an IPv6 host is written '[::1]:PORT'"
            )
        host, text = _loopback_host(text[1:end], channel), text[end + 2 :]
    elif ":" in text:
        head, text = text.rsplit(":", 1)
        host = _loopback_host(head, channel)
    first_text, dash, last_text = text.partition("-")
    first = _port(first_text, channel)
    last = _port(last_text, channel) if dash else min(first + DEFAULT_PARTICIPANTS - 1, 65535)
    count = last - first + 1
    if not 2 <= count <= MAX_PARTICIPANTS:
        raise UdpLoopbackConfigError(
            f"qp_udp channel {channel!r}: the range {first}-{last} has {max(count, 0)} ports; a "
            f"bus needs 2..{MAX_PARTICIPANTS} (one per participant), e.g. '{first}-{first + 3}'"
        )
    return UdpChannel(host, first, last)


# ---------------------------------------------------------------------------------------------
# Frames


def encode_frame(msg: Message) -> bytes:
    """One CAN frame as a datagram (see the module docstring for the layout).

    Raises
    ------
    UdpLoopbackError
        If the message is not a valid CAN or CAN FD frame (id too wide, data too long, a
        remote frame with data or a DLC above 8, a remote FD frame).
    """
    flags = (
        (FLAG_EXTENDED if msg.is_extended_id else 0)
        | (FLAG_REMOTE if msg.is_remote_frame else 0)
        | (FLAG_ERROR if msg.is_error_frame else 0)
        | (FLAG_FD if msg.is_fd else 0)
        | (FLAG_BRS if msg.bitrate_switch else 0)
        | (FLAG_ESI if msg.error_state_indicator else 0)
    )
    data = bytes(msg.data or b"")
    problem = _frame_problem(flags, msg.arbitration_id, msg.dlc if msg.is_remote_frame else None,
                             len(data))  # fmt: skip
    if problem is not None:
        raise UdpLoopbackError(f"cannot send {msg}: {problem[1]}")
    length = msg.dlc if msg.is_remote_frame else len(data)
    head = _HEADER.pack(MAGIC, flags, msg.arbitration_id, length)
    return head if msg.is_remote_frame else head + data


def _frame_problem(
    flags: int, can_id: int, remote_dlc: int | None, n_data: int
) -> tuple[str, str] | None:
    """(reason, detail) if the frame fields break a CAN rule, else None."""
    if flags & ~_KNOWN_FLAGS:
        return "bad_flags", f"unknown flag bits 0x{flags & ~_KNOWN_FLAGS:02x}"
    fd = bool(flags & FLAG_FD)
    if flags & (FLAG_BRS | FLAG_ESI) and not fd:
        return "bad_flags", "bit rate switch / error state indicator on a classic frame"
    if flags & FLAG_REMOTE and (fd or flags & FLAG_ERROR):
        return "bad_flags", "a remote frame cannot be a CAN FD or an error frame"
    id_bits = 29 if flags & FLAG_EXTENDED else 11
    if not 0 <= can_id < (1 << id_bits):
        return "bad_id", f"arbitration id 0x{can_id:x} does not fit in {id_bits} bits"
    if remote_dlc is not None:
        if n_data or not 0 <= remote_dlc <= 8:
            return "bad_length", "a remote frame carries no data and a DLC of 0..8"
        return None
    if n_data not in (_FD_LENGTHS if fd else range(9)):
        kind = "CAN FD" if fd else "classic CAN"
        return "bad_length", f"{n_data} data bytes is not a {kind} frame length"
    return None


def decode_frame(datagram: bytes) -> Message:
    """Inverse of :func:`encode_frame` (``timestamp`` left 0).

    Raises
    ------
    UdpLoopbackError
        With ``reason`` (``short``, ``bad_magic``, ``bad_flags``, ``bad_id``, ``bad_length``)
        if the datagram is not exactly one valid frame.
    """
    reason, result = _decode(datagram)
    if reason is not None:
        err = UdpLoopbackError(f"refused datagram ({reason}): {result}")
        err.reason = reason  # type: ignore[attr-defined]
        raise err
    return result  # type: ignore[return-value]


def _decode(datagram: bytes) -> tuple[str | None, Any]:
    if len(datagram) < HEADER_BYTES:
        return "short", f"{len(datagram)} bytes, the header alone is {HEADER_BYTES}"
    magic, flags, can_id, length = _HEADER.unpack_from(datagram)
    if magic != MAGIC:
        return "bad_magic", f"first byte 0x{magic:02x}, expected 0x{MAGIC:02x}"
    remote = bool(flags & FLAG_REMOTE)
    n_data = len(datagram) - HEADER_BYTES
    if not remote and n_data != length:
        return "bad_length", f"length field {length} but {n_data} data bytes"
    problem = _frame_problem(flags, can_id, length if remote else None, n_data)
    if problem is not None:
        return problem
    msg = Message(
        arbitration_id=can_id,
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=remote,
        is_error_frame=bool(flags & FLAG_ERROR),
        is_fd=bool(flags & FLAG_FD),
        bitrate_switch=bool(flags & FLAG_BRS),
        error_state_indicator=bool(flags & FLAG_ESI),
        dlc=length,
        data=datagram[HEADER_BYTES:],
    )
    return None, msg


# ---------------------------------------------------------------------------------------------
# The bus


class UdpLoopbackBus(BusABC):
    """CAN bus between processes on one machine, over unicast UDP on a loopback address.

    Parameters
    ----------
    channel
        ``[HOST:]FIRST[-LAST]``: loopback host (default 127.0.0.1) and the port range the
        participants share (``FIRST`` alone: four ports). See the module docstring.
    can_filters
        python-can filters, applied in software.
    receive_own_messages
        Also receive the frames this bus sends (``is_rx`` False), as SocketCAN can.
    rcvbuf_bytes
        Receive buffer to ask the kernel for, bytes.
    kwargs
        Other python-can options (``bitrate``, ...) are accepted and have no effect.

    Attributes
    ----------
    port
        The UDP port this bus took.
    frames_sent, frames_received
        Frames sent and delivered.
    malformed
        Datagrams refused; ``malformed_counts`` splits them by reason (``short``,
        ``bad_magic``, ``bad_flags``, ``bad_id``, ``bad_length``, ``foreign_sender``).
    dropped
        Datagrams the kernel dropped because the receive buffer was full.
    reports_drops
        Whether the kernel reports those drops (Linux); if False, ``dropped`` stays 0.

    Examples
    --------
    >>> import can
    >>> a = can.Bus(interface="qp_udp", channel="127.0.0.1:15990-15991")
    >>> b = can.Bus(interface="qp_udp", channel="127.0.0.1:15990-15991")
    >>> a.send(can.Message(arbitration_id=0x123, data=b"hi"))
    >>> bytes(b.recv(timeout=1.0).data)
    b'hi'
    >>> a.shutdown(); b.shutdown()
    """

    def __init__(
        self,
        channel: Any = DEFAULT_CHANNEL,
        can_filters: Any = None,
        receive_own_messages: bool = False,
        rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
        **kwargs: Any,
    ) -> None:
        self.udp_channel = parse_channel(channel)
        ch = self.udp_channel
        self._sock, self.port = _bind_first_free(ch, rcvbuf_bytes)
        self._peers = [(ch.host, p) for p in ch.ports if p != self.port]
        self._own: deque[Message] | None = deque() if receive_own_messages else None
        self.reports_drops = False
        if _SO_RXQ_OVFL is not None:
            with contextlib.suppress(OSError):
                self._sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
                self.reports_drops = True
        self._cmsg_bytes = socket.CMSG_SPACE(4) if self.reports_drops else 0
        self._state = BusState.ACTIVE
        self._can_protocol = CanProtocol.CAN_FD
        self.channel = str(ch)
        self.channel_info = f"qp_udp {ch} (port {self.port})"
        self.frames_sent = 0
        self.frames_received = 0
        self.malformed = 0
        self.malformed_counts: Counter[str] = Counter()
        self.dropped = 0
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)
        logger.debug("opened %s", self.channel_info)

    # -- sending

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Send one frame to every other port of the range.

        Parameters
        ----------
        msg
            The frame.
        timeout
            Longest wait, s, for room in the send buffer (None: as long as it takes; 0: none).

        Raises
        ------
        UdpLoopbackError
            (a ``can.CanOperationError``) if the bus is shut down or listen-only, the message
            is not a valid frame, or the kernel refuses the datagram.
        """
        self._check_open()
        if self._state is BusState.PASSIVE:
            raise UdpLoopbackError(f"{self.channel_info} is listen-only (state PASSIVE)")
        datagram = encode_frame(msg)
        deadline = None if timeout is None else time.monotonic() + timeout
        for addr in self._peers:
            self._send_to(datagram, addr, deadline)
        self.frames_sent += 1
        if self._own is not None:
            own = _copy(msg)
            own.timestamp = time.time()
            own.is_rx = False
            own.channel = self.channel
            self._own.append(own)

    def _send_to(self, datagram: bytes, addr: tuple[str, int], deadline: float | None) -> None:
        while True:
            try:
                self._sock.sendto(datagram, addr)
                return
            except (BlockingIOError, InterruptedError):
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise UdpLoopbackError(
                        f"{self.channel_info}: send buffer full, frame not sent to port {addr[1]}"
                    ) from None
                select.select([], [self._sock], [], left)
            except ConnectionRefusedError:
                # An ICMP "port unreachable" for an earlier datagram (a participant that left):
                # not this datagram's fate, so send it again.
                continue
            except OSError as exc:
                raise UdpLoopbackError(f"{self.channel_info}: send failed: {exc}") from exc

    # -- receiving

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._own:
            return self._own.popleft(), False
        self._check_open()
        deadline = None if timeout is None else time.monotonic() + timeout
        for _ in range(_MAX_SKIPPED_PER_CALL):
            try:
                datagram, ancdata, _flags, addr = self._sock.recvmsg(
                    _MAX_DATAGRAM + 1, self._cmsg_bytes
                )
            except (BlockingIOError, InterruptedError):
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None, False
                try:
                    ready, _, _ = select.select([self._sock], [], [], left)
                except (OSError, ValueError) as exc:  # closed under us by another thread
                    raise UdpLoopbackError(f"{self.channel_info}: receive failed: {exc}") from exc
                if not ready:
                    return None, False
                continue
            except ConnectionRefusedError:
                continue  # see _send_to
            except OSError as exc:
                raise UdpLoopbackError(f"{self.channel_info}: receive failed: {exc}") from exc
            if ancdata:
                self._note_drops(ancdata)
            msg = self._accept(datagram, addr)
            if msg is not None:
                return msg, False
        return None, False

    def _accept(self, datagram: bytes, addr: Any) -> Message | None:
        if addr[0] != self.udp_channel.host or addr[1] not in self.udp_channel.ports:
            self._refuse("foreign_sender", f"datagram from {addr[0]}:{addr[1]}")
            return None
        reason, result = _decode(datagram)
        if reason is not None:
            self._refuse(reason, result)
            return None
        result.timestamp = time.time()
        result.channel = self.channel
        self.frames_received += 1
        return result

    def _note_drops(self, ancdata: list) -> None:
        for level, kind, data in ancdata:
            if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(data) >= 4:
                total = struct.unpack("=I", data[:4])[0]
                if total > self.dropped:
                    logger.warning(
                        "%s: %d frames dropped, receive buffer full (read more often)",
                        self.channel_info,
                        total - self.dropped,
                    )
                    self.dropped = total

    def _refuse(self, reason: str, detail: str) -> None:
        self.malformed += 1
        self.malformed_counts[reason] += 1
        level = logging.WARNING if self.malformed_counts[reason] == 1 else logging.DEBUG
        logger.log(level, "%s refused a datagram (%s): %s", self.channel_info, reason, detail)

    # -- state and lifetime

    @property
    def state(self) -> BusState:
        """ACTIVE, or PASSIVE (listen-only: :meth:`send` refuses)."""
        return self._state

    @state.setter
    def state(self, new_state: BusState) -> None:
        if new_state not in (BusState.ACTIVE, BusState.PASSIVE):
            raise UdpLoopbackError(f"state {new_state} cannot be set; use ACTIVE or PASSIVE")
        self._state = new_state

    def fileno(self) -> int:
        """The UDP socket's descriptor: readable when a frame (or a refused datagram) waits.

        Frames of ``receive_own_messages`` do not make it readable.
        """
        return self._sock.fileno()

    def flush_tx_buffer(self) -> None:
        """Nothing to flush: every frame leaves in :meth:`send` (dronecan calls this)."""

    def _check_open(self) -> None:
        if self._is_shutdown:
            raise UdpLoopbackError(f"{self.channel_info} is shut down")

    def shutdown(self) -> None:
        """Close the socket (the port is free again). Safe to call twice."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._sock.close()

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return [{"interface": "qp_udp", "channel": DEFAULT_CHANNEL}]


def _copy(msg: Message) -> Message:
    return Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        dlc=msg.dlc,
        data=bytes(msg.data or b""),
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
    )


def _bind_first_free(ch: UdpChannel, rcvbuf_bytes: int) -> tuple[socket.socket, int]:
    """A non-blocking UDP socket bound to the first free port of the range."""
    for port in ch.ports:
        sock = socket.socket(ch.family, socket.SOCK_DGRAM)
        try:
            # No SO_REUSEADDR: binding must fail on a port another participant holds.
            sock.bind((ch.host, port))
        except OSError as exc:
            sock.close()
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                continue
            raise UdpLoopbackConfigError(
                f"qp_udp channel {ch}: cannot bind {ch.host}:{port}: {exc}"
            ) from exc
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        return sock, port
    raise UdpLoopbackConfigError(
        f"qp_udp channel {ch}: all {len(ch.ports)} ports are taken (one per participant); "
        f"close a participant or widen the range, e.g. '{ch.host}:{ch.first_port}-"
        f"{min(ch.first_port + 2 * len(ch.ports) - 1, 65535)}'"
    )
