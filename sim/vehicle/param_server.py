"""The vehicle side of the MAVLink parameter protocol, over a loaded ``.params`` file.

PX4 puts integer parameters into PARAM_VALUE's float field byte-wise (the int32's four bytes
reinterpreted as a float32), and expects PARAM_SET the same way; clients such as MAVSDK and
QGroundControl decode so for every autopilot but ArduPilot. REAL32 values travel as floats.

PARAM_SET is checked against the schema (type, range, enumeration) and against the physics
(the airframe must still be buildable and able to hover). A refused value is answered with
the unchanged value and a reason; an accepted one with the new value, and it takes effect
at once through the ``on_change`` callback. Optionally every accepted change is written back
to the ``.params`` file atomically.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadpayload.firmware_params import (
    ParamFile,
    ParamFileError,
    ParamSet,
    ParamType,
    QuadPayloadError,
)
from quadpayload.firmware_params.paramfile import default_header, write_params
from quadpayload.firmware_params.schema import SCHEMA

log = logging.getLogger(__name__)


def encode_bytewise(value: float | int, ptype: ParamType) -> float:
    """PARAM_VALUE.param_value for a parameter (PX4: integers byte-wise)."""
    if ptype is ParamType.INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_bytewise(wire_value: float, ptype: ParamType) -> float | int:
    """Inverse of :func:`encode_bytewise` (a NaN bit pattern is a valid integer)."""
    if ptype is ParamType.INT32:
        return struct.unpack("<i", struct.pack("<f", wire_value))[0]
    return float(wire_value)


def param_id_text(raw: bytes | str) -> str:
    """PARAM_*.param_id (char[16], NUL-padded unless 16 long) as text; '' if not ASCII."""
    if isinstance(raw, str):
        raw = raw.encode("latin-1", errors="replace")
    raw = raw.split(b"\x00", 1)[0]
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError:
        return ""


@dataclass(frozen=True)
class ParamReply:
    """One PARAM_VALUE to send: name, value on the wire, type, count and index."""

    name: str
    wire_value: float
    ptype: int
    count: int
    index: int


class ParamRefused(QuadPayloadError):
    """A PARAM_SET was refused; the message says why and what is allowed."""


class ParamServer:
    """Parameter table, index order fixed at load time (the schema's order).

    Parameters
    ----------
    param_file
        The loaded file (its comment lines are kept on write-back).
    path
        File to write accepted changes back to, or None for no write-back.
    validate
        Called with the candidate :class:`ParamSet` before a change is accepted; raise
        :class:`~quadpayload.firmware_params.QuadPayloadError` to refuse it (e.g. an airframe that
        cannot hover).
    on_change
        Called with (new ParamSet, changed name) after a change is accepted.
    served
        A full PX4 parameter dump (:func:`firmware_params.px4_dump.read_param_dump`) to serve
        instead of the schema's set: its names, in its order (a stock PX4 has no QP_*).
        Parameters of the schema take their live values (and can be set); the others are
        served as the dump has them, read-only.
    """

    def __init__(
        self,
        param_file: ParamFile,
        path: str | Path | None = None,
        validate: Callable[[ParamSet], None] | None = None,
        on_change: Callable[[ParamSet, str], None] | None = None,
        served: Sequence[Any] | None = None,
    ) -> None:
        self.file = param_file
        if not self.file.lines:
            self.file.lines = list(default_header())
        self.path = None if path is None else Path(path)
        self.validate = validate
        self.on_change = on_change
        self._raw: dict[str, Any] = {}
        if served is None:
            self.names: tuple[str, ...] = tuple(n for n in SCHEMA if n in param_file.params)
        else:
            self._raw = {e.name: e for e in served if e.name not in SCHEMA}
            self.names = tuple(e.name for e in served)
        self._index = {n: i for i, n in enumerate(self.names)}

    @property
    def params(self) -> ParamSet:
        return self.file.params

    @property
    def count(self) -> int:
        return len(self.names)

    def reply_for(self, name: str) -> ParamReply:
        raw = self._raw.get(name)
        if raw is not None:
            return ParamReply(name, encode_bytewise(raw.value, raw.ptype), int(raw.ptype),
                              self.count, self._index[name])  # fmt: skip
        ptype = SCHEMA[name].type
        value = self.params[name]
        return ParamReply(
            name, encode_bytewise(value, ptype), int(ptype), self.count, self._index[name]
        )

    def all_replies(self) -> list[ParamReply]:
        """PARAM_REQUEST_LIST: every parameter, in index order."""
        return [self.reply_for(n) for n in self.names]

    def read(self, name: str, index: int) -> ParamReply | None:
        """PARAM_REQUEST_READ: by index if ``index >= 0``, else by name; None if unknown."""
        if index >= 0:
            return self.reply_for(self.names[index]) if index < self.count else None
        return self.reply_for(name) if name in self._index else None

    def set(self, name: str, wire_value: float, wire_type: int) -> ParamReply:
        """PARAM_SET. Returns the PARAM_VALUE to answer with (the new value).

        Raises
        ------
        ParamRefused
            If the name is unknown or the value is refused; for a known name the caller
            answers with :meth:`reply_for` (the unchanged value).
        """
        if name not in self._index:
            raise ParamRefused(f"parameter {name!r} does not exist")
        if name in self._raw:
            raise ParamRefused(f"{name} is served read-only here (not used by the simulator)")
        spec = SCHEMA[name]
        if wire_type not in (int(ParamType.INT32), int(ParamType.REAL32)):
            raise ParamRefused(f"{name}: param_type {wire_type} is not INT32 (6) or REAL32 (9)")
        # Decode by the type the client says it sent; PX4 does the same.
        value = decode_bytewise(wire_value, ParamType(wire_type))
        if isinstance(value, float) and not math.isfinite(value):
            raise ParamRefused(f"{name}: value {value} is not finite")
        if spec.type is ParamType.INT32 and isinstance(value, float):
            if value != int(value):
                raise ParamRefused(f"{name} is an integer parameter; {value:g} is not an integer")
            value = int(value)
        try:
            candidate = self.params.replace(**{name: value})
        except ParamFileError as exc:
            raise ParamRefused(f"{name}: {exc.message}") from None
        if candidate[name] == self.params[name]:
            return self.reply_for(name)
        if self.validate is not None:
            try:
                self.validate(candidate)
            except QuadPayloadError as exc:
                raise ParamRefused(f"{name} = {value}: {exc}") from None
        self.file.params = candidate
        if self.path is not None:
            try:
                write_params(self.path, self.file)
            except OSError as exc:
                log.warning("could not write %s back: %s", self.path, exc)
        if self.on_change is not None:
            self.on_change(candidate, name)
        return self.reply_for(name)
