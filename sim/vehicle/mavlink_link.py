"""MAVLink links of the simulated vehicle: UDP (out/in), TCP (server/client), serial.

Encoding (unsigned frames: :mod:`.framing`), parsing, CRC and signing are pymavlink's (the
project dialect, :mod:`quadpayload.sim.wire.dialect`); this module owns only the sockets. Each
peer (a UDP source address, a TCP connection, a serial device) gets its own :class:`Channel`
with its own parser, sequence number and signing state, and a reply always leaves through the
channel the request came in on, as MAVSDK needs. Streams go to every channel of a link.

Link URLs (``?mode=normal`` or ``?mode=onboard`` selects PX4's stream-rate table)::

    udpout:HOST:PORT     send to HOST:PORT from an ephemeral port; replies come back there
    udpin:HOST:PORT      listen on HOST:PORT; stream to every peer that has sent something
    tcpin:HOST:PORT      TCP server; stream to every connected client
    tcp:HOST:PORT        TCP client (reconnects every second while the server is down)
    serial:DEVICE[:BAUD] or DEVICE[:BAUD] for a path starting with /dev/

Malformed bytes, bad CRCs, refused signatures and unknown message ids are dropped and
counted in :class:`LinkStats`; they never raise.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs

from quadpayload.sim.vehicle.framing import frame
from quadpayload.sim.wire.dialect import mavlink as mav
from quadpayload.sim.wire.signing import (
    LinkError,
    Signing,
    SigningMAVLink,
    signing_timestamp_now,
)
from quadpayload.sim.wire.tlog import TlogWriter

log = logging.getLogger(__name__)

#: Largest write (one UDP datagram) a channel gathers packets into, bytes.
MAX_DATAGRAM_BYTES = 1400
#: Peers a UDP-in link keeps (oldest forgotten first).
MAX_UDP_PEERS = 8
_RECV_BYTES = 65536


@dataclass(frozen=True)
class LinkSpec:
    """A parsed link URL."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600
    mode: str = "onboard"
    url: str = ""


def parse_link_url(url: str, default_mode: str = "onboard") -> LinkSpec:
    """Parse a link URL (see the module docstring).

    Raises
    ------
    LinkError
        Naming the URL and the expected forms.
    """
    text, _, query = url.partition("?")
    mode = parse_qs(query).get("mode", [default_mode])[0] if query else default_mode
    if mode not in ("onboard", "normal"):
        raise LinkError(f"link {url!r}: mode must be 'onboard' or 'normal', got {mode!r}")
    if text.startswith("/dev/"):
        text = "serial:" + text
    kind, _, rest = text.partition(":")
    if kind == "serial":
        device, _, baud = rest.partition(":")
        if not device:
            raise LinkError(f"link {url!r}: expected serial:DEVICE[:BAUD]")
        try:
            return LinkSpec("serial", device=device, baud=int(baud or 57600), mode=mode, url=url)
        except ValueError:
            raise LinkError(f"link {url!r}: baud rate {baud!r} is not an integer") from None
    if kind not in ("udpout", "udpin", "udp", "tcpin", "tcp"):
        raise LinkError(
            f"link {url!r}: unknown kind {kind!r}; use udpout:HOST:PORT, udpin:HOST:PORT, "
            "tcpin:HOST:PORT, tcp:HOST:PORT or serial:DEVICE[:BAUD]"
        )
    host, _, port = rest.rpartition(":")
    try:
        port_no = int(port)
    except ValueError:
        raise LinkError(
            f"link {url!r}: expected {kind}:HOST:PORT; port {port!r} is not an integer"
        ) from None
    if not host or not 0 <= port_no <= 65535:
        raise LinkError(f"link {url!r}: expected {kind}:HOST:PORT with a port in 0..65535")
    return LinkSpec("udpin" if kind == "udp" else kind, host, port_no, mode=mode, url=url)


@dataclass
class LinkStats:
    """Counters of one link (all channels)."""

    packets_rx: int = 0
    packets_tx: int = 0
    bad_bytes: int = 0
    junk_runs: int = 0
    bad_packets: int = 0
    unknown_packets: int = 0
    unsigned_refused: int = 0
    bad_signature_refused: int = 0
    tx_errors: int = 0

    @property
    def errors(self) -> int:
        """Everything dropped on reception (SYS_STATUS errors_comm)."""
        return (
            self.junk_runs
            + self.bad_packets
            + self.unknown_packets
            + self.unsigned_refused
            + self.bad_signature_refused
        )


class Channel:
    """One peer: its parser/encoder state and how to send bytes to it."""

    def __init__(
        self,
        link: Link,
        peer: Any,
        write: Callable[[bytes], None],
        src_system: int,
        src_component: int,
    ) -> None:
        self.link = link
        self.peer = peer
        self._write = write
        self._out = bytearray()
        self.mav = SigningMAVLink(None, src_system, src_component)
        self.mav.robust_parsing = True
        self._components: dict[int, mav.MAVLink] = {}
        self.last_rx_s = time.monotonic()
        if link.signing_state is not None:
            # One signing state per link, shared by its peers: a packet replayed from another
            # source address meets the same stream timestamps and is refused.
            self.mav.signing = link.signing_state

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mav.HEADER_LEN_V1 + 2

    def send(self, msg: mav.MAVLink_message, src_component: int | None = None) -> None:
        """Encode (and sign) ``msg`` for this peer; it leaves at the next :meth:`flush`.

        Packets are gathered into one write per flush (up to ``MAX_DATAGRAM_BYTES``), as PX4
        does on UDP: fewer datagrams, fewer wake-ups of the receiver. ``src_component`` sends
        as another component of the vehicle's system (a peripheral such as the cable encoder),
        with its own sequence numbers, as a separate device on the bus would.
        """
        enc = self.mav if src_component is None else self._encoder(src_component)
        buf = frame(msg, enc)  # msg.pack(enc)'s bytes, the payload packed once per message
        enc.seq = (enc.seq + 1) % 256
        if len(self._out) + len(buf) > MAX_DATAGRAM_BYTES:
            self.flush()
        self._out += buf
        self.link.stats.packets_tx += 1
        if self.link.tlog is not None:
            self.link.tlog.write_packet(buf)

    def _encoder(self, component: int) -> mav.MAVLink:
        if component == self.mav.srcComponent:
            return self.mav
        enc = self._components.get(component)
        if enc is None:
            enc = SigningMAVLink(None, self.mav.srcSystem, component)
            self._components[component] = enc
            if self.link.signing_state is not None:
                enc.signing = self.link.signing_state
        return enc

    def flush(self) -> None:
        """Write what :meth:`send` gathered."""
        if not self._out:
            return
        data, self._out = bytes(self._out), bytearray()
        try:
            self._write(data)
        except OSError:
            self.link.stats.tx_errors += 1

    def feed(self, data: bytes, datagram: bool = False) -> list[mav.MAVLink_message]:
        """Parse received bytes; return the good messages, count and drop the rest.

        With ``datagram`` (UDP) a packet never continues into the next datagram, so an
        incomplete one at the end is dropped (and counted) instead of swallowing the start
        of the next datagram.
        """
        self.last_rx_s = time.monotonic()
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # pymavlink's robust parser should not raise; never let it stop us
            log.debug("parser raised on %d bytes from %s", len(data), self.peer, exc_info=True)
            self.link.stats.bad_packets += 1
            self._reset_parser()
            return []
        if datagram and self.mav.buf_len() > 0:
            self.link.stats.bad_packets += 1
            self._reset_parser()
        good = []
        st = self.link.stats
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                reason = getattr(m, "reason", "")
                if reason == "Bad prefix":
                    st.bad_bytes += len(m.data)
                    st.junk_runs += 1
                elif "signature" in reason:
                    raw = m.data
                    if len(raw) > 2 and raw[0] == mav.PROTOCOL_MARKER_V2 and raw[2] & 1:
                        st.bad_signature_refused += 1
                    else:
                        st.unsigned_refused += 1
                else:
                    st.bad_packets += 1
                continue
            if mtype.startswith("UNKNOWN"):
                st.unknown_packets += 1
                continue
            st.packets_rx += 1
            if self.link.tlog is not None:
                self.link.tlog.write_packet(m.get_msgbuf())
            good.append(m)
        return good


class Link:
    """Base class: a set of channels behind one socket (or device)."""

    def __init__(
        self,
        spec: LinkSpec,
        src_system: int,
        src_component: int,
        signing: Signing | None = None,
        tlog: TlogWriter | None = None,
    ) -> None:
        self.spec = spec
        self.src_system = src_system
        self.src_component = src_component
        self.signing = signing
        self.signing_state: mav.MAVLinkSigning | None = None
        if signing is not None:
            st = mav.MAVLinkSigning()
            st.secret_key = signing.key
            st.sign_outgoing = True
            st.link_id = signing.link_id
            st.timestamp = signing_timestamp_now()
            self.signing_state = st
        self.tlog = tlog
        self.stats = LinkStats()
        self.channels: list[Channel] = []

    def filenos(self) -> list[int]:
        """File descriptors to wait on for input."""
        raise NotImplementedError

    def poll(self) -> list[tuple[mav.MAVLink_message, Channel]]:
        """Read everything waiting (non-blocking); return (message, channel it came on)."""
        raise NotImplementedError

    def broadcast(self, msg: mav.MAVLink_message, src_component: int | None = None) -> None:
        """Send a stream message to every channel of this link (as ``src_component``, see
        :meth:`Channel.send`)."""
        for ch in self.channels:
            ch.send(msg, src_component)

    def flush(self) -> None:
        for ch in self.channels:
            ch.flush()

    def close(self) -> None:
        raise NotImplementedError

    def _new_channel(self, peer: Any, write: Callable[[bytes], None]) -> Channel:
        ch = Channel(self, peer, write, self.src_system, self.src_component)
        self.channels.append(ch)
        return ch


class UdpLink(Link):
    """``udpout`` (send to a fixed peer) and ``udpin`` (listen; answer whoever speaks)."""

    def __init__(self, spec: LinkSpec, *args: Any, **kwargs: Any) -> None:
        super().__init__(spec, *args, **kwargs)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self._by_peer: dict[Any, Channel] = {}
        self._target: Any = None
        try:
            if spec.kind == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((spec.host, spec.port))
            else:
                target = (socket.gethostbyname(spec.host), spec.port)
                # The reply socket listens on loopback only unless the peer is elsewhere.
                loopback = target[0].startswith("127.")
                self.sock.bind(("127.0.0.1" if loopback else "0.0.0.0", 0))
                self._target = target
                self._channel_for(target)
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"link {spec.url}: {exc.strerror or exc}") from None

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def _channel_for(self, addr: Any, channel: Channel | None = None) -> Channel:
        ch = self._by_peer.get(addr)
        if ch is None:
            if len(self._by_peer) >= MAX_UDP_PEERS:
                evictable = [c for c in self.channels if c.peer != self._target]
                oldest = min(evictable, key=lambda c: c.last_rx_s)
                self.channels.remove(oldest)
                del self._by_peer[oldest.peer]
            if channel is None:
                channel = Channel(self, addr, self._writer(addr), self.src_system,
                                  self.src_component)  # fmt: skip
            self.channels.append(channel)
            self._by_peer[addr] = ch = channel
        return ch

    def _writer(self, addr: Any) -> Callable[[bytes], None]:
        return lambda buf: self.sock.sendto(buf, addr)

    def filenos(self) -> list[int]:
        return [self.sock.fileno()]

    def poll(self) -> list[tuple[mav.MAVLink_message, Channel]]:
        out = []
        for _ in range(1000):  # bounded: never starve the physics behind a flood
            try:
                data, addr = self.sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on a later call
                if exc.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH):
                    continue
                raise
            ch = self._by_peer.get(addr)
            if ch is None:
                # A new peer gets a channel (and the telemetry streams) only once it has sent
                # a valid (and, with signing, correctly signed) packet: junk or forged traffic
                # from spoofed addresses opens nothing.
                candidate = Channel(self, addr, self._writer(addr), self.src_system,
                                    self.src_component)  # fmt: skip
                msgs = candidate.feed(data, datagram=True)
                if not msgs:
                    continue
                ch = self._channel_for(addr, candidate)
            else:
                msgs = ch.feed(data, datagram=True)
            out.extend((m, ch) for m in msgs)
        return out

    def close(self) -> None:
        self.sock.close()


class TcpServerLink(Link):
    """``tcpin``: accept clients; stream to all of them."""

    def __init__(self, spec: LinkSpec, *args: Any, **kwargs: Any) -> None:
        super().__init__(spec, *args, **kwargs)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((spec.host, spec.port))
        except OSError as exc:
            self.server.close()
            raise LinkError(f"link {spec.url}: {exc.strerror or exc}") from None
        self.server.listen(4)
        self.server.setblocking(False)
        self._socks: dict[Channel, socket.socket] = {}

    @property
    def local_address(self) -> tuple[str, int]:
        return self.server.getsockname()

    def filenos(self) -> list[int]:
        return [self.server.fileno(), *(s.fileno() for s in self._socks.values())]

    def poll(self) -> list[tuple[mav.MAVLink_message, Channel]]:
        while True:
            try:
                conn, addr = self.server.accept()
            except (BlockingIOError, InterruptedError):
                break
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(0.05)
            ch = self._new_channel(addr, conn.sendall)
            self._socks[ch] = conn
            log.info("TCP client %s connected", addr)
        return _poll_streams(self, self._socks)

    def close(self) -> None:
        for s in self._socks.values():
            s.close()
        self.server.close()


class TcpClientLink(Link):
    """``tcp``: connect to a server, retrying every second while it is not there."""

    def __init__(self, spec: LinkSpec, *args: Any, **kwargs: Any) -> None:
        super().__init__(spec, *args, **kwargs)
        self._socks: dict[Channel, socket.socket] = {}
        self._next_try_s = 0.0
        self._connect()

    def _connect(self) -> None:
        now = time.monotonic()
        if self._socks or now < self._next_try_s:
            return
        self._next_try_s = now + 1.0
        try:
            conn = socket.create_connection((self.spec.host, self.spec.port), timeout=0.2)
        except OSError:
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(0.05)
        ch = self._new_channel((self.spec.host, self.spec.port), conn.sendall)
        self._socks[ch] = conn

    def filenos(self) -> list[int]:
        return [s.fileno() for s in self._socks.values()]

    def poll(self) -> list[tuple[mav.MAVLink_message, Channel]]:
        self._connect()
        return _poll_streams(self, self._socks)

    def close(self) -> None:
        for s in self._socks.values():
            s.close()


def _poll_streams(link: Link, socks: dict[Channel, socket.socket]) -> list:
    out = []
    if not socks:
        return out
    readable, _, _ = select.select(list(socks.values()), [], [], 0)
    for ch, s in list(socks.items()):
        if s not in readable:
            continue
        try:
            data = s.recv(_RECV_BYTES)
        except (BlockingIOError, InterruptedError, TimeoutError):
            continue
        except OSError:
            data = b""
        if not data:
            log.info("TCP peer %s disconnected", ch.peer)
            s.close()
            del socks[ch]
            link.channels.remove(ch)
            continue
        out.extend((m, ch) for m in ch.feed(data))
    return out


class SerialLink(Link):
    """A serial device (raw mode, 8N1, the given baud rate), opened with termios."""

    def __init__(self, spec: LinkSpec, *args: Any, **kwargs: Any) -> None:
        import termios
        import tty

        super().__init__(spec, *args, **kwargs)
        try:
            self.fd = os.open(spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"link {spec.url}: cannot open {spec.device}: {exc.strerror}") from None
        speed = getattr(termios, f"B{spec.baud}", None)
        try:
            tty.setraw(self.fd)
            if speed is not None:
                attrs = termios.tcgetattr(self.fd)
                attrs[4] = attrs[5] = speed
                termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error:
            pass  # a pty or a file: the baud rate does not apply
        self._new_channel(spec.device, self._write)

    def _write(self, buf: bytes) -> None:
        view = memoryview(buf)
        deadline = time.monotonic() + 0.1
        while view and time.monotonic() < deadline:
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                select.select([], [self.fd], [], 0.01)
                continue
            view = view[n:]

    def filenos(self) -> list[int]:
        return [self.fd]

    def poll(self) -> list[tuple[mav.MAVLink_message, Channel]]:
        out = []
        ch = self.channels[0]
        for _ in range(64):
            try:
                data = os.read(self.fd, _RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not data:
                break
            out.extend((m, ch) for m in ch.feed(data))
        return out

    def close(self) -> None:
        os.close(self.fd)


def open_link(
    spec: LinkSpec,
    src_system: int,
    src_component: int,
    signing: Signing | None = None,
    tlog: TlogWriter | None = None,
) -> Link:
    """Open the link a :class:`LinkSpec` describes."""
    cls = {
        "udpout": UdpLink,
        "udpin": UdpLink,
        "tcpin": TcpServerLink,
        "tcp": TcpClientLink,
        "serial": SerialLink,
    }[spec.kind]
    return cls(spec, src_system, src_component, signing=signing, tlog=tlog)


@dataclass
class LinkSet:
    """All links of the vehicle, with one select() over them."""

    links: list[Link] = field(default_factory=list)

    def filenos(self) -> list[int]:
        return [fd for link in self.links for fd in link.filenos()]

    def wait(self, timeout_s: float, extra_fds: tuple[int, ...] = ()) -> None:
        """Block until input is waiting on some link (or ``extra_fds``), or ``timeout_s``
        has passed."""
        fds = self.filenos() + list(extra_fds)
        if timeout_s <= 0:
            return
        if fds:
            with contextlib.suppress(InterruptedError, ValueError, OSError):
                select.select(fds, [], [], timeout_s)
        else:
            time.sleep(timeout_s)

    def poll(self) -> list[tuple[mav.MAVLink_message, Channel]]:
        out = []
        for link in self.links:
            out.extend(link.poll())
        return out

    def broadcast(self, msg: mav.MAVLink_message) -> None:
        for link in self.links:
            link.broadcast(msg)

    def flush(self) -> None:
        for link in self.links:
            link.flush()

    @property
    def errors(self) -> int:
        return sum(link.stats.errors for link in self.links)

    def close(self) -> None:
        for link in self.links:
            with contextlib.suppress(OSError):
                link.flush()
            link.close()
