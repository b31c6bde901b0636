"""A fault-injection UDP proxy: loss, delay, jitter, duplication, reordering, corruption, cut.

The proxy sits between two UDP peers. It listens on one address (the *client* side: whoever
sends to it first, e.g. a vehicle's ``udpout`` link) and forwards every datagram to the
*forward* address (e.g. a bridge's ``udpin``) from its own ephemeral port; what comes back
to that port goes to the client's last address. The two directions are ``"up"`` (client ->
forward) and ``"down"`` (forward -> client), each with its own fault schedule and counters.

Which datagrams are lost, duplicated, held back, corrupted and how long each one is delayed
is decided by a seeded generator per direction that draws the same number of values for
every datagram: the fault schedule of datagram n is a pure function of (seed, direction, n)
(:func:`fault_schedule`), so a run is reproducible up to the timing of the peers themselves.

Faults, applied in this order to each datagram of a direction:

- cut: after ``cut_after_s`` (or :meth:`FaultProxy.cut`), everything is dropped both ways;
- loss: dropped with probability ``loss``;
- corrupt: one random bit of one random byte flipped with probability ``corrupt``;
- duplicate: sent twice with probability ``duplicate`` (each copy with its own delay);
- delay and jitter: each copy leaves ``delay_s + U(0, jitter_s)`` after it arrived (jitter
  larger than the peers' packet interval reorders packets, as on a real network);
- reorder: with probability ``reorder`` a datagram is held back and sent just after the next
  one of its direction (or after ``REORDER_HOLD_MAX_S`` if none follows).

The proxy binds to loopback unless told otherwise and stops after ``duration_s``.

Examples
--------
>>> with FaultProxy(("127.0.0.1", 0), ("127.0.0.1", 9), FaultSpec(loss=0.1), duration_s=5):
...     pass
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import random
import select
import socket
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.firmware_params.validate import check_positive

log = logging.getLogger(__name__)

#: Longest a reordered datagram waits for the next one of its direction, s.
REORDER_HOLD_MAX_S = 0.1
#: Largest UDP payload read, bytes.
_RECV_BYTES = 65536
#: Datagrams read per socket per loop turn (bounded: a flood cannot starve delivery).
_BURST = 256
#: Longest single wait of the loop, s (stop requests are seen this fast).
_TICK_S = 0.05
DIRECTIONS = ("up", "down")


class ProxyError(QuadPayloadError, ValueError):
    """A fault specification or proxy address is invalid, or the proxy cannot bind."""


@dataclass(frozen=True)
class FaultSpec:
    """What the proxy does to the datagrams (the same for both directions).

    Attributes
    ----------
    loss, duplicate, reorder, corrupt
        Probabilities in [0, 1] per datagram.
    delay_s
        Fixed one-way delay, s.
    jitter_s
        Extra delay drawn uniformly in [0, jitter_s] per datagram copy, s.
    cut_after_s
        Drop everything after this long since the proxy started, s (None: never).
    seed
        Seed of the fault schedule.
    """

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    cut_after_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "corrupt"):
            p = getattr(self, name)
            if not (isinstance(p, int | float) and math.isfinite(p) and 0.0 <= p <= 1.0):
                raise ProxyError(f"--{name} must be a probability in [0, 1], got {p!r}")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 60.0):
                raise ProxyError(f"{name} must be within 0 .. 60 s, got {v!r}")
        if self.cut_after_s is not None:
            check_positive("--cut-after", self.cut_after_s, ProxyError, allow_zero=True)


@dataclass(frozen=True)
class Fault:
    """The fate of one datagram (see :func:`fault_schedule`)."""

    lost: bool
    corrupt_at: float | None
    """Relative position (in [0, 1)) of the byte whose bit is flipped, None if intact."""
    corrupt_bit: int
    copies: int
    delays_s: tuple[float, ...]
    held: bool


class _Schedule:
    """The seeded fault generator of one direction: seven draws per datagram, always."""

    def __init__(self, spec: FaultSpec, direction: str) -> None:
        self.spec = spec
        self._rng = random.Random(f"quadpayload-proxy:{spec.seed}:{direction}")

    def next(self) -> Fault:
        s, r = self.spec, self._rng
        u_loss, u_dup, u_reorder, u_corrupt, u_pos, u_bit, u_j1 = (r.random() for _ in range(7))
        u_j2 = r.random()
        copies = 2 if u_dup < s.duplicate else 1
        delays = (s.delay_s + u_j1 * s.jitter_s, s.delay_s + u_j2 * s.jitter_s)[:copies]
        return Fault(
            lost=u_loss < s.loss,
            corrupt_at=u_pos if u_corrupt < s.corrupt else None,
            corrupt_bit=int(u_bit * 8) % 8,
            copies=copies,
            delays_s=delays,
            held=u_reorder < s.reorder,
        )


def fault_schedule(spec: FaultSpec, direction: str, n: int) -> list[Fault]:
    """The fates of the first ``n`` datagrams of ``direction`` (``"up"`` or ``"down"``)."""
    if direction not in DIRECTIONS:
        raise ProxyError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    sched = _Schedule(spec, direction)
    return [sched.next() for _ in range(n)]


def corrupt_bytes(data: bytes, at: float, bit: int) -> bytes:
    """``data`` with bit ``bit`` of the byte at relative position ``at`` flipped."""
    if not data:
        return data
    buf = bytearray(data)
    buf[min(int(at * len(buf)), len(buf) - 1)] ^= 1 << bit
    return bytes(buf)


@dataclass
class DirectionStats:
    """Counters of one direction, datagrams."""

    received: int = 0
    delivered: int = 0
    lost: int = 0
    cut: int = 0
    corrupted: int = 0
    duplicated: int = 0
    reordered: int = 0
    no_peer: int = 0
    send_errors: int = 0
    bytes_in: int = 0


@dataclass
class ProxyStats:
    """Counters of both directions."""

    up: DirectionStats = field(default_factory=DirectionStats)
    down: DirectionStats = field(default_factory=DirectionStats)

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {"up": asdict(self.up), "down": asdict(self.down)}


def parse_address(text: str, what: str = "address") -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port).

    Raises
    ------
    ProxyError
        Naming the argument and the expected form.
    """
    host, sep, port = text.rpartition(":")
    try:
        port_no = int(port)
    except ValueError:
        port_no = -1
    if not sep or not host or not 0 <= port_no <= 65535:
        raise ProxyError(f"{what} {text!r}: expected HOST:PORT with a port in 0..65535")
    return host, port_no


class FaultProxy:
    """The proxy (see the module docstring), run in a thread; a context manager.

    Parameters
    ----------
    listen
        (host, port) to listen on for the client; port 0 picks a free one
        (:attr:`listen_address` says which).
    forward
        (host, port) to forward to.
    spec
        The faults.
    duration_s
        Stop after this long, s (bounded: a forgotten proxy does not run forever).

    Raises
    ------
    ProxyError
        If an address cannot be bound or resolved.
    """

    def __init__(
        self,
        listen: tuple[str, int],
        forward: tuple[str, int],
        spec: FaultSpec = FaultSpec(),
        duration_s: float = 600.0,
    ) -> None:
        check_positive("--duration", duration_s, ProxyError)
        self.spec = spec
        self.duration_s = float(duration_s)
        self.stats = ProxyStats()
        self._client: tuple[str, int] | None = None
        self._cut = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._sched = {d: _Schedule(spec, d) for d in DIRECTIONS}
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._held: dict[str, tuple[float, bytes] | None] = {d: None for d in DIRECTIONS}
        self._order = 0
        self._t0 = time.monotonic()
        try:
            self.forward = (socket.gethostbyname(forward[0]), int(forward[1]))
        except OSError as exc:
            raise ProxyError(f"--forward {forward[0]}: cannot resolve ({exc})") from None
        self._ls = self._bind(listen, "--listen")
        self._fs = self._bind(
            ("127.0.0.1" if self.forward[0].startswith("127.") else "0.0.0.0", 0), "forward side"
        )

    @staticmethod
    def _bind(addr: tuple[str, int], what: str) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(addr)
        except OSError as exc:
            s.close()
            raise ProxyError(f"{what} {addr[0]}:{addr[1]}: {exc.strerror or exc}") from None
        s.setblocking(False)
        with contextlib.suppress(OSError):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        return s

    # ------------------------------------------------------------------ control
    @property
    def listen_address(self) -> tuple[str, int]:
        """Where the client should send, (host, port)."""
        return self._ls.getsockname()

    @property
    def forward_side_address(self) -> tuple[str, int]:
        """The proxy's own address as the forward peer sees it."""
        return self._fs.getsockname()

    def cut(self) -> None:
        """Drop everything from now on, both directions (thread-safe)."""
        self._cut.set()

    def restore(self) -> None:
        """Undo :meth:`cut` (``cut_after_s`` still applies)."""
        self._cut.clear()

    @property
    def is_cut(self) -> bool:
        c = self.spec.cut_after_s
        return self._cut.is_set() or (c is not None and time.monotonic() - self._t0 >= c)

    def start(self) -> FaultProxy:
        """Run the proxy in a daemon thread."""
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self.run, name="fault-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop and close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("proxy thread did not stop within %g s", timeout_s)
        self.close()

    def close(self) -> None:
        self._ls.close()
        self._fs.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ loop
    def run(self) -> ProxyStats:
        """Relay until stopped or ``duration_s`` has passed; return the counters."""
        end = self._t0 + self.duration_s
        socks = [self._ls, self._fs]
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            wait = min(_TICK_S, end - now)
            nxt = self._next_due()
            if nxt is not None:
                wait = max(0.0, min(wait, nxt - now))
            try:
                readable, _, _ = select.select(socks, [], [], wait)
            except (OSError, ValueError):
                break  # sockets closed under us
            for s in readable:
                self._drain(s, "up" if s is self._ls else "down")
            self._deliver_due(time.monotonic())
        return self.stats

    def _next_due(self) -> float | None:
        times = [self._queue[0][0]] if self._queue else []
        times += [h[0] + REORDER_HOLD_MAX_S for h in self._held.values() if h is not None]
        return min(times) if times else None

    def _drain(self, sock: socket.socket, direction: str) -> None:
        for _ in range(_BURST):
            try:
                data, addr = sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # ICMP port unreachable from an earlier send: not this datagram
            if direction == "up":
                self._client = addr
            elif addr != self.forward:
                continue  # only the forward peer speaks on this side
            self._accept(direction, data, time.monotonic())

    def _accept(self, direction: str, data: bytes, now: float) -> None:
        st: DirectionStats = getattr(self.stats, direction)
        st.received += 1
        st.bytes_in += len(data)
        fault = self._sched[direction].next()
        if self.is_cut:
            st.cut += 1
            return
        if fault.lost:
            st.lost += 1
            return
        if fault.corrupt_at is not None:
            data = corrupt_bytes(data, fault.corrupt_at, fault.corrupt_bit)
            st.corrupted += 1
        if fault.copies > 1:
            st.duplicated += 1
        if fault.held and self._held[direction] is None:
            st.reordered += 1
            self._held[direction] = (now, data)
            return
        last = now
        for d in fault.delays_s:
            last = max(last, now + d)
            self._push(now + d, direction, data)
        held = self._held[direction]
        if held is not None:
            # Just after the datagram that overtook it.
            self._held[direction] = None
            self._push(last + 1e-6, direction, held[1])

    def _push(self, t: float, direction: str, data: bytes) -> None:
        self._order += 1
        heapq.heappush(self._queue, (t, self._order, direction, data))

    def _deliver_due(self, now: float) -> None:
        for d in DIRECTIONS:
            held = self._held[d]
            if held is not None and now - held[0] >= REORDER_HOLD_MAX_S:
                self._held[d] = None
                self._push(now, d, held[1])
        while self._queue and self._queue[0][0] <= now:
            _, _, direction, data = heapq.heappop(self._queue)
            self._send(direction, data)

    def _send(self, direction: str, data: bytes) -> None:
        st: DirectionStats = getattr(self.stats, direction)
        if self.is_cut:
            st.cut += 1
            return
        if direction == "up":
            sock, dest = self._fs, self.forward
        else:
            sock, dest = self._ls, self._client
            if dest is None:
                st.no_peer += 1
                return
        try:
            sock.sendto(data, dest)
        except OSError:
            st.send_errors += 1
            return
        st.delivered += 1


def stats_table(stats: ProxyStats) -> str:
    """A plain-text table of the counters, one row per direction."""
    names = list(asdict(stats.up))
    rows = [["direction", *names]]
    for d in DIRECTIONS:
        rows.append([d, *(str(v) for v in asdict(getattr(stats, d)).values())])
    widths = [max(len(r[i]) for r in rows) for i in range(len(names) + 1)]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows)


def summary(stats: ProxyStats) -> dict[str, Any]:
    """The counters as a JSON-ready dict."""
    return stats.as_dict()
