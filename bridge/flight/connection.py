"""The bridge's side of the MAVLink link: connect, heartbeat, parameters, streams, modes, time.

Everything here works with any pymavlink connection string (``udpin:127.0.0.1:14540``,
``tcp:host:port``, ``/dev/ttyACM0``, ...), and every wait is bounded by a timeout that ends in
a :class:`LinkError` telling the user what to check.

PX4 conventions (DESIGN.md): integer parameters travel byte-wise (the int32's bytes in the
float field of PARAM_VALUE); HEARTBEAT ``custom_mode = main << 16 | sub << 24``; modes change
with COMMAND_LONG DO_SET_MODE; stream rates with SET_MESSAGE_INTERVAL; TIMESYNC times are ns.
"""

from __future__ import annotations

import logging
import math
import os
import statistics
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from quadpayload.firmware_params import (
    PHYSICS_PARAMS,
    Airframe,
    ParamFileError,
    ParamSet,
    ParamType,
    QuadPayloadError,
)
from quadpayload.firmware_params.paramfile import check_value
from quadpayload.firmware_params.schema import SCHEMA
from quadpayload.sim.wire.px4_modes import (
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_AUTO_LAND,
    PX4_SUB_AUTO_LOITER,
)

log = logging.getLogger(__name__)

#: MAV_COMP_ID_ONBOARD_COMPUTER: the companion computer's component id.
COMPANION_COMPONENT_ID = 191

# PX4 main / sub modes (custom_mode = main << 16 | sub << 24).
MODES: dict[str, tuple[int, int]] = {
    "offboard": (PX4_MAIN_OFFBOARD, 0),
    "hold": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    "land": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
}

_MAV_CMD_COMPONENT_ARM_DISARM = 400
_MAV_CMD_DO_SET_MODE = 176
_MAV_CMD_SET_MESSAGE_INTERVAL = 511
_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
_MAV_MODE_FLAG_SAFETY_ARMED = 128
_MAV_RESULT_ACCEPTED = 0
_MAV_RESULT_IN_PROGRESS = 5
_MAV_AUTOPILOT_INVALID = 8


class LinkError(QuadPayloadError, ConnectionError):
    """The vehicle did not answer as expected (no heartbeat, parameters, acknowledgement)."""


class CommandRefusedError(LinkError):
    """The vehicle answered a COMMAND_LONG with a result other than ACCEPTED."""


def open_link(
    url: str,
    *,
    source_system: int = 255,
    source_component: int = COMPANION_COMPONENT_ID,
    dialect: str | None = None,
) -> Any:
    """Open a MAVLink 2 connection with pymavlink.

    Parameters
    ----------
    url
        Any pymavlink connection string.
    source_system, source_component
        Our ids (default: system 255, MAV_COMP_ID_ONBOARD_COMPUTER).
    dialect
        pymavlink dialect name; default: the project's dialect if it is installed (it carries
        PAYLOAD_STATE), else ``common``.
    """
    from pymavlink import mavutil

    os.environ["MAVLINK20"] = "1"  # pymavlink chooses the wire protocol from this variable
    dialect = dialect or project_dialect()
    try:
        return mavutil.mavlink_connection(
            url,
            source_system=source_system,
            source_component=source_component,
            dialect=dialect,
            autoreconnect=True,
        )
    except (OSError, ValueError) as exc:
        raise LinkError(f"cannot open MAVLink connection {url!r}: {exc}") from None


def project_dialect() -> str:
    """Make the project dialect (common + PAYLOAD_STATE) known to pymavlink; return its name.

    The generated module ships in :mod:`quadpayload.sim.wire.dialect`, whose
    ``register_with_mavutil`` makes it importable where ``mavutil`` looks for dialects (nothing is
    regenerated).
    """
    from quadpayload.sim.wire.dialect import DIALECT_NAME, register_with_mavutil

    register_with_mavutil()
    return DIALECT_NAME


def recv_until(
    conn: Any,
    accept: Callable[[Any], bool],
    timeout_s: float,
    on_message: Callable[[Any], None] | None = None,
) -> Any | None:
    """Receive until ``accept(msg)`` holds or ``timeout_s`` passes; return the message or None.

    Every message received meanwhile is passed to ``on_message`` (e.g. to keep telemetry).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None
        msg = conn.recv_match(blocking=True, timeout=min(remaining, 0.1))
        if msg is None:
            continue
        if on_message is not None:
            on_message(msg)
        if msg.get_type() != "BAD_DATA" and accept(msg):
            return msg


def wait_heartbeat(conn: Any, timeout_s: float = 10.0, system_id: int | None = None) -> Any:
    """Wait for an autopilot's HEARTBEAT; set it as the connection's target.

    Heartbeats of ground stations and other companions (autopilot MAV_AUTOPILOT_INVALID) are
    skipped.

    Raises
    ------
    LinkError
        After ``timeout_s`` without one.
    """

    def is_vehicle(m: Any) -> bool:
        return (
            m.get_type() == "HEARTBEAT"
            and m.autopilot != _MAV_AUTOPILOT_INVALID
            and (system_id is None or m.get_srcSystem() == system_id)
        )

    hb = recv_until(conn, is_vehicle, timeout_s)
    if hb is None:
        raise LinkError(
            f"no vehicle heartbeat within {timeout_s:g} s: is the vehicle running and sending "
            "to this address (PX4 onboard link: UDP 14540)?"
        )
    conn.target_system = hb.get_srcSystem()
    conn.target_component = hb.get_srcComponent()
    return hb


#: MAV_STATE_BOOT: a vehicle whose heartbeat says so is not ready to arm or fly yet.
MAV_STATE_BOOT = 1
#: How long a booting vehicle may take (the simulated one compiles its physics on a fresh
#: install: 15-30 s on a quiet 2-core machine, minutes on a loaded one), s.
READY_TIMEOUT_S = 300.0


def wait_ready(conn: Any, heartbeat: Any, timeout_s: float = READY_TIMEOUT_S) -> Any:
    """Return the first heartbeat of the connection's target that is not MAV_STATE_BOOT
    (``heartbeat`` itself if it is not).

    Raises
    ------
    LinkError
        If the vehicle still boots after ``timeout_s``, or stops sending heartbeats.
    """
    if heartbeat.system_status != MAV_STATE_BOOT:
        return heartbeat

    def is_ready(m: Any) -> bool:
        return (
            m.get_type() == "HEARTBEAT"
            and m.get_srcSystem() == conn.target_system
            and m.get_srcComponent() == conn.target_component
            and m.system_status != MAV_STATE_BOOT
        )

    hb = recv_until(conn, is_ready, timeout_s)
    if hb is None:
        raise LinkError(f"the vehicle is still starting (MAV_STATE_BOOT) after {timeout_s:g} s")
    return hb


def decode_param_value(msg: Any) -> float | int:
    """The value of a PARAM_VALUE, decoding integer types byte-wise as PX4 sends them.

    The float field's four bytes are read from the packet itself, so every int32 (including
    those whose bytes form a NaN) comes back exactly.
    """
    ptype = int(msg.param_type)
    if ptype in (9, 10):  # REAL32, REAL64
        return float(msg.param_value)
    raw = _param_value_bytes(msg)
    fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}.get(ptype)
    if fmt is None:
        raise LinkError(f"parameter {msg.param_id}: unsupported MAV_PARAM_TYPE {ptype}")
    size = struct.calcsize(fmt)
    return struct.unpack(fmt, raw[:size])[0]


def _param_value_bytes(msg: Any) -> bytes:
    buf = msg.get_msgbuf()
    if buf and buf[0] in (0xFD, 0xFE):
        header = 10 if buf[0] == 0xFD else 6
        payload = bytes(buf[header : header + 4])
        return payload + b"\x00" * (4 - len(payload))  # MAVLink 2 trims trailing zeros
    return struct.pack("<f", msg.param_value)


def encode_param_value(value: float | int, ptype: int) -> float:
    """The float to put in PARAM_SET / PARAM_VALUE for ``value`` (byte-wise for INT32).

    An int32 whose bytes form a signalling NaN (0x7F800001..0x7FBFFFFF and the negative
    counterparts) cannot pass through a Python float: the conversion to double sets its quiet
    bit. No parameter of the schema comes near those values; :func:`send_param_set` sends
    every int32 exactly.
    """
    if ptype == ParamType.INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def param_set_message(
    mav: Any,
    target_system: int,
    target_component: int,
    name: str,
    value: float | int,
    ptype: int,
) -> Any:
    """A PARAM_SET for ``name`` whose value field holds the exact bytes (INT32 byte-wise).

    Unlike :func:`encode_param_value`, every int32 survives, also those whose bytes form a
    float32 signalling NaN: pymavlink packs the field from a Python float, which would set
    the NaN's quiet bit, so the payload of an INT32 is packed here from the int's bytes.
    ``mav`` is the connection's ``MAVLink`` object (``conn.mav``); send with ``mav.send``.
    """
    msg = mav.param_set_encode(target_system, target_component, name.encode(),
                               encode_param_value(value, ptype), ptype)  # fmt: skip
    if ptype == ParamType.INT32:
        raw = struct.pack("<i", int(value))

        class ExactParamSet(type(msg)):  # type: ignore[misc]
            def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
                rest = self.unpacker.pack(0.0, self.target_system, self.target_component,
                                          self._param_id_raw, self.param_type)[4:]  # fmt: skip
                return self._pack(mav, self.crc_extra, raw + rest, force_mavlink1=force_mavlink1)

        msg.__class__ = ExactParamSet
    return msg


def send_param_set(conn: Any, name: str, value: float | int, ptype: int) -> None:
    """Send PARAM_SET ``name = value`` (MAV_PARAM_TYPE ``ptype``) to the connection's target,
    byte-exact (see :func:`param_set_message`)."""
    conn.mav.send(param_set_message(conn.mav, conn.target_system, conn.target_component,
                                    name, value, ptype))  # fmt: skip


@dataclass(frozen=True)
class VehicleParams:
    """Every parameter the vehicle reported: name -> (value, MAV_PARAM_TYPE).

    Attributes
    ----------
    values
        As the vehicle served them.
    local
        The companion's own ``.params`` file (``fly --airframe FILE``): it gives what the
        vehicle does not serve (a stock PX4 has no QP_* parameters); what the vehicle does
        serve (CA_ROTOR*, COM_*, THR_MDL_FAC) wins.
    """

    values: dict[str, tuple[float | int, int]]
    local: ParamSet | None = None

    def paramset(self) -> ParamSet:
        """The parameters this project knows, the vehicle's merged over :attr:`local`.

        Only what the bridge uses is validated (the airframe's parameters, see
        :data:`AIRFRAME_PARAMS`): a stock PX4 serves hundreds of parameters, and those the
        bridge does not use may take any of PX4's values (e.g. COM_OBL_RC_ACT = 0).
        """
        known: dict[str, float | int] = {}
        for name, (value, _t) in self.values.items():
            spec = SCHEMA.get(name)
            if spec is None:
                continue
            try:
                known[name] = check_value(spec, value)
            except ParamFileError as exc:
                if name in AIRFRAME_PARAMS:
                    raise ParamFileError(f"{exc.message} (as the vehicle serves it)",
                                         name=name) from None  # fmt: skip
                log.info("vehicle parameter %s = %r not used here; not validated", name, value)
        source = "vehicle"
        if self.local is not None:
            for name, value in self.local.items():
                known.setdefault(name, value)
            source = f"vehicle + {self.local.source or 'local file'}"
        return ParamSet(known, source=source)

    def airframe(self) -> Airframe:
        """The Airframe built from the vehicle's parameters (ParamFileError names what lacks)."""
        params = self.paramset()
        missing = [n for n in PHYSICS_PARAMS if n not in params]
        if missing and self.local is None:
            raise ParamFileError(
                f"the vehicle serves no {', '.join(missing[:3])}"
                f"{' ...' if len(missing) > 3 else ''} (a stock PX4 has no QP_* parameters): "
                "give the airframe's physics with --airframe FILE",
                name=missing[0],
            )
        return Airframe.from_params(params)


#: What the bridge uses of the vehicle's parameters (validated; the rest is not).
AIRFRAME_PARAMS: frozenset[str] = frozenset(
    (*PHYSICS_PARAMS, "CA_ROTOR_COUNT", "CA_AIRFRAME", "THR_MDL_FAC")
)


def fetch_params(
    conn: Any,
    timeout_s: float = 20.0,
    retry_after_s: float = 0.5,
    on_message: Callable[[Any], None] | None = None,
) -> VehicleParams:
    """Fetch all parameters: PARAM_REQUEST_LIST, then PARAM_REQUEST_READ for missing indices.

    Parameters
    ----------
    conn
        Connection with its target set (:func:`wait_heartbeat`).
    timeout_s
        Overall limit.
    retry_after_s
        Quiet time after which missing indices are requested one by one.

    Raises
    ------
    LinkError
        If the full set has not arrived after ``timeout_s`` (names how many are missing).
    """
    target = (conn.target_system, conn.target_component)
    conn.mav.param_request_list_send(*target)
    by_index: dict[int, Any] = {}
    count: int | None = None
    deadline = time.monotonic() + timeout_s
    last_new = time.monotonic()
    while time.monotonic() < deadline:
        msg = recv_until(
            conn,
            lambda m: m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == target[0],
            min(retry_after_s, max(deadline - time.monotonic(), 0.0)),
            on_message,
        )
        if msg is not None:
            count = int(msg.param_count)
            if 0 <= msg.param_index < count and msg.param_index not in by_index:
                by_index[int(msg.param_index)] = msg
                last_new = time.monotonic()
            if len(by_index) == count:
                break
            continue
        if count is None:
            conn.mav.param_request_list_send(*target)  # nothing at all yet: ask again
            continue
        if time.monotonic() - last_new >= retry_after_s:
            missing = [i for i in range(count) if i not in by_index]
            log.info("re-requesting %d missing parameter(s)", len(missing))
            for i in missing:
                conn.mav.param_request_read_send(*target, b"", i)
            last_new = time.monotonic()
    if count is None or len(by_index) != count:
        have = len(by_index)
        raise LinkError(
            f"parameters incomplete after {timeout_s:g} s ({have} of {count or '?'}): "
            "check the link quality, or raise the timeout"
        )
    values = {}
    for msg in by_index.values():
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        values[name.rstrip("\x00")] = (decode_param_value(msg), int(msg.param_type))
    return VehicleParams(values)


#: Tries of a command that changes nothing when repeated (stream requests, mode, arming): at
#: 50 % loss each way 16 fail one time in 100, 8 one in 10 (docs/reliability.md, defect 15).
IDEMPOTENT_TRIES = 16


def command_long(
    conn: Any,
    command: int,
    params: Iterable[float] = (),
    timeout_s: float = 4.0,
    retries: int = 8,
    on_message: Callable[[Any], None] | None = None,
) -> int:
    """Send COMMAND_LONG and wait for its COMMAND_ACK; resend on silence.

    ``retries`` tries in ``timeout_s``; 8 by default (30 % loss each way fails half the trips).

    Returns the MAV_RESULT (ACCEPTED = 0).

    Raises
    ------
    LinkError
        Without an acknowledgement after ``retries`` attempts.
    """
    p = [float(v) for v in params] + [0.0] * 7
    for attempt in range(retries):
        conn.mav.command_long_send(
            conn.target_system, conn.target_component, command, attempt, *p[:7]
        )
        ack = recv_until(
            conn,
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == command
            and m.result != _MAV_RESULT_IN_PROGRESS,
            timeout_s / retries,
            on_message,
        )  # fmt: skip
        if ack is not None:
            return int(ack.result)
    raise LinkError(f"no COMMAND_ACK for command {command} after {timeout_s:g} s")


def set_message_interval(
    conn: Any, message_id: int, rate_hz: float, on_message: Callable[[Any], None] | None = None
) -> bool:
    """Ask for ``message_id`` at ``rate_hz`` (SET_MESSAGE_INTERVAL); return whether accepted.

    Idempotent, so it is retried twice as long as other commands (16 tries of 0.5 s): at
    50 % loss each way a round trip succeeds one time in four, and eight tries left one of the
    start-up stream requests unacknowledged (docs/reliability.md, defect 15).
    """
    interval_us = 1e6 / rate_hz if rate_hz > 0 else -1
    result = command_long(
        conn,
        _MAV_CMD_SET_MESSAGE_INTERVAL,
        (message_id, interval_us),
        timeout_s=8.0,
        retries=IDEMPOTENT_TRIES,
        on_message=on_message,
    )
    if result != _MAV_RESULT_ACCEPTED:
        log.warning("vehicle refused message %d at %g Hz (MAV_RESULT %d)", message_id,
                    rate_hz, result)  # fmt: skip
    return result == _MAV_RESULT_ACCEPTED


def set_mode(
    conn: Any,
    mode: str,
    *,
    armed: bool = True,
    on_message: Callable[[Any], None] | None = None,
    timeout_s: float = 6.0,
) -> None:
    """Switch the PX4 flight mode (``offboard``, ``hold`` or ``land``) with DO_SET_MODE,
    :data:`IDEMPOTENT_TRIES` times (asking for the mode the vehicle is in changes nothing).

    Raises
    ------
    CommandRefusedError
        If the vehicle refuses (e.g. OFFBOARD before it has seen a steady command stream).
    """
    main, sub = MODES[mode]
    base = _MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (_MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    result = command_long(
        conn,
        _MAV_CMD_DO_SET_MODE,
        (base, main, sub),
        timeout_s,
        IDEMPOTENT_TRIES,
        on_message=on_message,
    )
    if result != _MAV_RESULT_ACCEPTED:
        raise CommandRefusedError(f"vehicle refused mode {mode.upper()} (MAV_RESULT {result})")


def arm(
    conn: Any,
    arm: bool = True,
    on_message: Callable[[Any], None] | None = None,
    timeout_s: float = 6.0,
) -> None:
    """Arm (or disarm) with COMPONENT_ARM_DISARM, retried as :func:`set_mode`."""
    result = command_long(conn, _MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,),
                          timeout_s, IDEMPOTENT_TRIES, on_message=on_message)  # fmt: skip
    if result != _MAV_RESULT_ACCEPTED:
        what = "arming" if arm else "disarming"
        raise CommandRefusedError(f"vehicle refused {what} (MAV_RESULT {result})")


def mode_of(heartbeat: Any) -> tuple[int, int]:
    """(main, sub) PX4 mode of a HEARTBEAT."""
    cm = int(heartbeat.custom_mode)
    return (cm >> 16) & 0xFF, (cm >> 24) & 0xFF


def mode_name(heartbeat: Any) -> str:
    """``offboard``, ``hold``, ``land`` or ``main.sub`` for other modes."""
    main_sub = mode_of(heartbeat)
    for name, ms in MODES.items():
        if ms == main_sub:
            return name
    return f"{main_sub[0]}.{main_sub[1]}"


@dataclass(frozen=True)
class TimesyncEstimate:
    """Link round trip and clock offset from TIMESYNC exchanges.

    Attributes
    ----------
    rtt_s
        Smallest round-trip time seen, s.
    rtt_median_s
        Median round trip, s.
    offset_s
        Vehicle clock minus our clock (``time.monotonic``), s, from the fastest exchange.
    samples
        Exchanges that were answered.
    """

    rtt_s: float
    rtt_median_s: float
    offset_s: float
    samples: int


def estimate_timesync(
    conn: Any,
    n: int = 10,
    timeout_s: float = 0.5,
    clock_ns: Callable[[], int] = time.monotonic_ns,
    on_message: Callable[[Any], None] | None = None,
) -> TimesyncEstimate:
    """Estimate link latency and clock offset with ``n`` TIMESYNC requests (tc1 = 0).

    The vehicle answers with tc1 = its time and our ts1 echoed; the fastest exchange gives
    the offset (its error is at most half its round trip).

    Raises
    ------
    LinkError
        If no request was answered.
    """
    rtts, offsets = [], []
    for _ in range(n):
        ts1 = clock_ns()
        conn.mav.timesync_send(0, ts1)
        reply = recv_until(
            conn,
            # tc1 is the vehicle's time; it may be 0 (a lockstep vehicle before its first
            # step), so the reply is recognised by our echoed ts1 alone.
            lambda m, ts1=ts1: m.get_type() == "TIMESYNC" and m.ts1 == ts1,
            timeout_s,
            on_message,
        )
        if reply is None:
            continue
        now = clock_ns()
        rtt = now - ts1
        rtts.append(rtt * 1e-9)
        offsets.append((reply.tc1 - (ts1 + rtt / 2)) * 1e-9)
    if not rtts:
        raise LinkError("the vehicle answered no TIMESYNC request: is TIMESYNC supported?")
    best = min(range(len(rtts)), key=rtts.__getitem__)
    return TimesyncEstimate(rtts[best], statistics.median(rtts), offsets[best], len(rtts))


def answer_timesync(conn: Any, msg: Any, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
    """Answer the vehicle's own TIMESYNC request (tc1 = 0), as a PX4 companion should."""
    if msg.get_type() == "TIMESYNC" and msg.tc1 == 0 and not math.isnan(msg.ts1):
        conn.mav.timesync_send(clock_ns(), msg.ts1)
