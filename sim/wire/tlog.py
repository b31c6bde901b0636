"""A ``.tlog`` of every MAVLink packet both ways, safe against a crash of the process.

One writer for both sides: the simulated vehicle (``quadpayload sim --log``) and the bridge
(``quadpayload fly --log``); it lives on the lower floor so both can use it.

The format is the one QGroundControl, MAVProxy and pymavlink's ``mavlogdump.py`` read: for
each packet an 8-byte big-endian timestamp (microseconds since the Unix epoch), then the raw
packet as it went over the wire (signature included).

Each record goes to the operating system in one unbuffered ``write`` call, so when the
process dies (SIGKILL, a crash in a native library) the file holds every record written before,
never half a record: the loss is 0 ms, within the 100 ms the issue allows. (A crash of the
whole machine is another matter; :meth:`TlogWriter.sync` forces the data to the disk.)
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from quadpayload.firmware_params import QuadPayloadError

log = logging.getLogger(__name__)

_HEADER = struct.Struct(">Q")


class TlogError(QuadPayloadError, OSError):
    """The telemetry log cannot be written (path, permissions, disk full)."""


class TlogWriter:
    """Append MAVLink packets to a ``.tlog`` file.

    Parameters
    ----------
    path
        File to create (truncated if it exists); its directory is created.
    clock
        Wall-clock time source in seconds since the epoch (the format stores epoch
        microseconds); injectable for tests.

    Examples
    --------
    >>> import tempfile, os
    >>> from pymavlink.dialects.v20 import common
    >>> d = tempfile.mkdtemp()
    >>> with TlogWriter(os.path.join(d, "x.tlog")) as w:
    ...     w.write_packet(common.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(
    ...         common.MAVLink(None)))
    >>> os.path.getsize(os.path.join(d, "x.tlog"))
    29
    """

    def __init__(self, path: str | Path, clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self._clock = clock
        self._lock = threading.Lock()
        self.packets = 0
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd: int | None = os.open(
                self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644
            )
        except OSError as exc:
            raise TlogError(f"cannot create telemetry log {self.path}: {exc.strerror}") from None

    def write_packet(self, raw: bytes | bytearray, t_s: float | None = None) -> None:
        """Write one packet with its timestamp (now, unless ``t_s`` is given)."""
        t_us = int((self._clock() if t_s is None else t_s) * 1e6)
        record = _HEADER.pack(t_us) + bytes(raw)
        with self._lock:
            if self._fd is None:
                return  # closed: late callbacks from a connection being torn down
            try:
                os.write(self._fd, record)
            except OSError as exc:
                raise TlogError(f"cannot write telemetry log {self.path}: {exc.strerror}") from None
            self.packets += 1

    def write_message(self, msg: Any) -> None:
        """Write a pymavlink message (received or sent) by its wire bytes."""
        if msg.get_type() == "BAD_DATA":
            return  # not a packet: a reader could not parse it either
        buf = msg.get_msgbuf()
        if buf:
            self.write_packet(buf)

    def attach(self, connection: Any) -> None:
        """Log every packet ``connection`` (a pymavlink mavfile) receives or sends from now on.

        Uses pymavlink's own receive and send callbacks, which survive its switch between
        MAVLink 1 and 2 parsers.
        """
        connection.mav.set_callback(self.write_message)
        connection.mav.set_send_callback(self.write_message)

    def sync(self) -> None:
        """Force the written records to the disk (fsync)."""
        with self._lock:
            if self._fd is not None:
                os.fsync(self._fd)

    def close(self) -> None:
        with self._lock:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None
        log.info("telemetry log %s: %d packets", self.path, self.packets)

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
