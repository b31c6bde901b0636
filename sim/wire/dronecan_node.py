"""A minimal DroneCAN node over python-can: broadcast and non-blocking receive.

What both ends of the CAN motor path build on: the companion's
:class:`quadpayload.bridge.flight.outputs_can.CanMotorOutput` and the simulated ESCs'
:class:`quadpayload.sim.vehicle.can_esc.EscBus`. The wire format is
:mod:`quadpayload.sim.wire.dronecan`.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Iterable
from typing import Any

import numpy as np

from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.wire.dronecan import (
    NODE_STATUS,
    PRIORITY_NODE_STATUS,
    CanBusConfigError,
    CanId,
    DataType,
    DroneCanError,
    MalformedTransferError,
    TransferReceiver,
    encode_node_status,
    message_can_id,
    parse_can_id,
    transfer_frames,
)

logger = logging.getLogger(__name__)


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
        check_positive("rx_budget_s", rx_budget_s, CanBusConfigError)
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
