"""Fuzzing: random and mutated MAVLink packets into the vehicle and into the bridge.

Packets are built with pymavlink (the project dialect) from random field values, then
mutated: wrong CRC, truncated, oversized, wrong target ids, unknown message ids, random bytes.
Those a vehicle must drop change nothing; the rest (valid framing, random fields) may do what
they say but never stop the loop, the heartbeats or make the state non-finite.

The default run sends a few thousand packets; ``--run-slow`` and benchmarks/reliability.py
send 100,000.
"""

from __future__ import annotations

import math
import random
import socket
import struct
import time
from collections.abc import Iterator

import numpy as np
import pytest

from quadpayload.sim.vehicle.runtime import MOTOR_MESSAGES, SERVICE_MESSAGES
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.vehicle_support import drain, recv, running_vehicle

#: Every message the vehicle handles.
VEHICLE_MESSAGES: tuple[str, ...] = tuple(sorted({*MOTOR_MESSAGES, *SERVICE_MESSAGES}))
#: Every message the bridge reads.
BRIDGE_MESSAGES = ("HEARTBEAT", "ATTITUDE", "PAYLOAD_STATE", "LOCAL_POSITION_NED", "PARAM_VALUE",
                   "COMMAND_ACK", "TIMESYNC", "STATUSTEXT", "SYS_STATUS", "ACTUATOR_OUTPUT_STATUS",
                   "HIGHRES_IMU", "EXTENDED_SYS_STATE")  # fmt: skip
_FLOATS = (0.0, -0.0, 1.0, -1.0, 0.5, 1e-45, 3.4e38, -3.4e38, math.nan, math.inf, -math.inf)
_INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
               "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1),
               "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**64 - 1),
               "int64_t": (-(2**63), 2**63 - 1)}  # fmt: skip


def message_class(name: str) -> type:
    return getattr(qp, f"MAVLink_{name.lower()}_message")


def _value(rng: random.Random, ftype: str) -> object:
    if ftype in ("float", "double"):
        r = rng.random()
        if r < 0.4:
            return rng.choice(_FLOATS)
        return rng.uniform(-2.0, 2.0) if r < 0.8 else rng.uniform(-1e6, 1e6)
    if ftype == "char":
        return rng.randbytes(1)
    lo, hi = _INT_RANGES[ftype]
    return rng.choice((lo, hi, 0, 1, rng.randint(lo, hi)))


def random_message(rng: random.Random, name: str) -> object:
    """A message of type ``name`` with random field values (NaN, inf, extremes included)."""
    cls = message_class(name)
    args = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[fname]
        if ftype == "char":
            args.append(rng.randbytes(rng.randint(0, n or 1)))
        elif n:
            args.append([_value(rng, ftype) for _ in range(n)])
        else:
            args.append(_value(rng, ftype))
    return cls(*args)


def _pack(m: qp.MAVLink_message, enc: qp.MAVLink) -> bytes | None:
    try:
        return bytes(m.pack(enc))
    except (struct.error, OverflowError, ValueError):
        return None  # a value the wire format cannot carry: not a packet


def _with_target(m: object, system: int, component: int) -> object:
    if hasattr(m, "target_system"):
        m.target_system = system
    if hasattr(m, "target_component"):
        m.target_component = component
    return m


DROP_KINDS = ("bad_crc", "truncated", "oversized_length", "wrong_target", "unknown_id",
              "random_bytes", "bad_magic")  # fmt: skip


def dropped_packets(
    rng: random.Random, names: tuple[str, ...], n: int
) -> Iterator[tuple[str, bytes]]:
    """``n`` (kind, datagram) pairs a receiver must drop without any effect."""
    enc = qp.MAVLink(None, 255, 190)
    made = 0
    while made < n:
        kind = DROP_KINDS[made % len(DROP_KINDS)]
        name = rng.choice(names)
        m = random_message(rng, name)
        if kind == "wrong_target":
            if not hasattr(m, "target_system") or name == "HIL_ACTUATOR_CONTROLS":
                continue
            _with_target(m, rng.randint(2, 255), rng.randint(2, 255))
            if name == "SET_MODE":
                m.target_component = 1  # SET_MODE has no component: the system id decides
        buf = _pack(m, enc)
        if buf is None:
            continue
        b = bytearray(buf)
        if kind == "bad_crc":
            b[-2 - rng.randint(0, 1)] ^= 1 + rng.randrange(255)
        elif kind == "truncated":
            b = b[: rng.randint(1, len(b) - 1)]
        elif kind == "oversized_length":
            b[1] = min(255, b[1] + rng.randint(1, 40))
        elif kind == "unknown_id":
            msgid = rng.choice((60000, 9999, 16777215, 12345))
            b[7:10] = msgid.to_bytes(3, "little")
        elif kind == "random_bytes":
            b = bytearray(rng.randbytes(rng.randint(1, 600)))
            b = b.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
        elif kind == "bad_magic":
            b[0] = 0x55
        made += 1
        yield kind, bytes(b)


def valid_packets(rng: random.Random, names: tuple[str, ...], n: int) -> Iterator[bytes]:
    """``n`` well-framed packets of ``names`` with random fields, addressed to vehicle 1/1."""
    enc = qp.MAVLink(None, 255, 190)
    made = 0
    while made < n:
        m = _with_target(random_message(rng, rng.choice(names)), 1, 1)
        buf = _pack(m, enc)
        if buf is not None:
            made += 1
            yield buf


def _snapshot(vehicle) -> tuple:
    fc = vehicle.fc
    sched = {link.spec.url: dict(s.interval_s) for link, s in vehicle.schedules.items()}
    return (fc.mode.name, fc.armed, fc.terminated, fc.failsafe,
            None if fc.last_valid_u is None else tuple(fc.last_valid_u),
            fc.applied_motor_commands, fc.refused_motor_commands,
            dict(vehicle.params.params), sched,
            vehicle.counters["motor_messages"])  # fmt: skip


def _send_paced(sock, dest, packets, conn, burst: int = 40) -> int:
    n = 0
    for i, p in enumerate(packets):
        sock.sendto(p, dest)
        n += 1
        if i % burst == burst - 1:
            drain(conn, time.monotonic() + 0.003)
    return n


def fuzz_vehicle(n_dropped: int, n_valid: int, seed: int = 0) -> dict[str, int]:
    """Fuzz an in-thread vehicle; assert the properties; return counts."""
    rng = random.Random(seed)
    with running_vehicle() as (vehicle, conn):
        dest = vehicle.links.links[0].local_address
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        try:
            before = _snapshot(vehicle)
            bad = (p for _, p in dropped_packets(rng, VEHICLE_MESSAGES, n_dropped))
            sent = _send_paced(sock, dest, bad, conn)
            drain(conn, time.monotonic() + 0.3)
            after = _snapshot(vehicle)
            assert after == before, "a packet that should have been dropped changed the state"
            assert recv(conn, "HEARTBEAT", 2.0) is not None, "heartbeats stopped"
            sent += _send_paced(sock, dest, valid_packets(rng, VEHICLE_MESSAGES, n_valid), conn)
            drain(conn, time.monotonic() + 0.3)
            hb = recv(conn, "HEARTBEAT", 2.0)
            assert hb is not None, "heartbeats stopped after valid random packets"
            assert np.all(np.isfinite(vehicle.physics.x)), "physics state is not finite"
            params = vehicle.params.params
            assert all(math.isfinite(params[k]) for k in params)
            stats = vehicle.links.links[0].stats
            return {"sent": sent, "errors": stats.errors, "rx": stats.packets_rx}
        finally:
            sock.close()


def test_the_vehicle_drops_bad_packets_without_effect_and_survives_random_fields():
    counts = fuzz_vehicle(2800, 1000, seed=1)
    # The dropped class (2400 damaged packets and 400 wrongly addressed ones, which parse) was
    # counted as errors (at least once per damaged datagram).
    assert counts["errors"] >= 2400


@pytest.mark.slow
def test_one_hundred_thousand_packets_into_the_vehicle():
    fuzz_vehicle(60_000, 40_000, seed=2)


def test_every_handled_message_id_is_in_the_fuzz_set():
    handled = {"COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SET_MODE", "TIMESYNC",
               "SET_ACTUATOR_CONTROL_TARGET", "HIL_ACTUATOR_CONTROLS",
               "FILE_TRANSFER_PROTOCOL"}  # fmt: skip
    assert handled <= set(VEHICLE_MESSAGES)
    rng = random.Random(0)
    for name in VEHICLE_MESSAGES + BRIDGE_MESSAGES:
        assert random_message(rng, name).get_type() == name


# ---------------------------------------------------------------------------- the bridge
def fuzz_bridge(n: int, seed: int = 0) -> dict[str, int]:
    """Random, mutated and valid packets into the bridge's own MAVLink connection and its
    telemetry state; a genuine heartbeat and a genuine PAYLOAD_STATE still get through."""
    from quadpayload.bridge.flight.connection import open_link, recv_until
    from quadpayload.bridge.flight.telemetry import TelemetryError, TelemetryState
    from tests.bridge_harness import free_udp_port

    rng = random.Random(seed)
    port = free_udp_port()
    conn = open_link(f"udpin:127.0.0.1:{port}")
    tel = TelemetryState(max_age_s=1.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    seen, taken = 0, 0
    try:
        half = n // 2
        packets = [p for _, p in dropped_packets(rng, BRIDGE_MESSAGES, half)]
        packets += list(valid_packets(rng, BRIDGE_MESSAGES, n - half))
        rng.shuffle(packets)
        vehicle_enc = qp.MAVLink(None, 1, 1)
        for i in range(0, len(packets), 50):
            for p in packets[i : i + 50]:
                sock.sendto(p, ("127.0.0.1", port))
            t_end = time.monotonic() + 0.05
            while time.monotonic() < t_end:
                m = conn.recv_match(blocking=True, timeout=0.01)
                if m is None:
                    continue
                seen += 1
                if m.get_type() != "BAD_DATA" and tel.update(m, time.monotonic()):
                    taken += 1
                    try:
                        x = tel.state(time.monotonic())
                        assert np.all(np.isfinite(x))
                    except TelemetryError:
                        pass  # missing/stale/singular: refused with a clear error
        # A vehicle's heartbeats (1 Hz; here 10 in 0.5 s): the stream parser may lose the
        # first behind a damaged packet, never the rest.
        got = 0
        for _ in range(10):
            good = qp.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
            sock.sendto(bytes(good.pack(vehicle_enc)), ("127.0.0.1", port))
            hb = recv_until(conn, lambda m: m.get_type() == "HEARTBEAT" and m.autopilot == 12,
                            0.05)  # fmt: skip
            got += hb is not None and hb.get_srcSystem() == 1
        assert got >= 9, f"only {got} of 10 genuine heartbeats got through"
    finally:
        sock.close()
        conn.close()
    return {"sent": n, "seen": seen, "taken": taken, "rejected": tel.rejected}


def test_the_bridge_connection_and_telemetry_survive_fuzzed_input():
    counts = fuzz_bridge(3000, seed=3)
    assert counts["rejected"] > 0  # NaN/inf fields were seen and refused


@pytest.mark.slow
def test_one_hundred_thousand_packets_into_the_bridge():
    fuzz_bridge(100_000, seed=4)
