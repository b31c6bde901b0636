"""Attack trials behind the fuzz and security tests and benchmarks/reliability.py.

Random and malformed MAVLink into the vehicle and the bridge; forged, unsigned, wrong-key and
replayed signed commands into a signing vehicle. Every trial returns counts that the tests
assert on and the benchmark prints.
"""

from __future__ import annotations

import math
import random
import socket
import struct
import time
from collections.abc import Iterator

import numpy as np

from benchmarks._support import drain, recv, running_vehicle
from quadpayload.sim.vehicle.runtime import MOTOR_MESSAGES, SERVICE_MESSAGES
from quadpayload.sim.wire.dialect import mavlink as qp

# -------------------- fuzz (tests/test_reliability_fuzz.py)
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


# ---------------------------------------------------------------------------- the bridge
def fuzz_bridge(n: int, seed: int = 0) -> dict[str, int]:
    """Random, mutated and valid packets into the bridge's own MAVLink connection and its
    telemetry state; a genuine heartbeat and a genuine PAYLOAD_STATE still get through."""
    from benchmarks._support import free_udp_port
    from quadpayload.bridge.flight.connection import open_link, recv_until
    from quadpayload.bridge.flight.telemetry import (
        TelemetryError,
        TelemetryState,
        attitude_fields_from_state,
        payload_fields_from_state,
    )
    from quadpayload.sim.plant import state as STATE

    rng = random.Random(seed)
    port = free_udp_port()
    conn = open_link(f"udpin:127.0.0.1:{port}")
    tel = TelemetryState(max_age_s=1.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    seen, taken, refused_states = 0, 0, 0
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
                        refused_states += 1  # missing/stale/singular: refused, clearly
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
        # A vehicle's genuine ATTITUDE and PAYLOAD_STATE after all that: they arrive field for
        # field, and give the bridge exactly the state they describe.
        x_true = np.zeros(16)
        x_true[STATE.XP], x_true[STATE.DYP], x_true[STATE.ZP] = 0.3, -0.2, 1.5
        x_true[STATE.ALPHA], x_true[STATE.BETA] = math.pi / 2 + 0.05, -0.03
        x_true[STATE.PHI], x_true[STATE.DTHETA], x_true[STATE.PSI] = 0.02, 0.1, 0.4
        fresh = TelemetryState(max_age_s=1.0, system_id=1)
        genuine = [
            qp.MAVLink_attitude_message(4_000, **attitude_fields_from_state(x_true)),
            qp.MAVLink_payload_state_message(
                4_000_000, **payload_fields_from_state(x_true), tension=0.49, taut=1
            ),
        ]
        for msg in genuine:
            name = msg.get_type()
            for _ in range(3):  # behind a damaged packet the first copy may be lost
                sock.sendto(bytes(msg.pack(vehicle_enc)), ("127.0.0.1", port))
                m = recv_until(conn, lambda m, name=name: m.get_type() == name
                               and m.get_srcSystem() == 1, 0.2)  # fmt: skip
                if m is not None:
                    break
            assert m is not None, f"a genuine {name} did not get through"
            assert fresh.update(m, time.monotonic()), f"a genuine {name} was refused"
        np.testing.assert_allclose(fresh.state(time.monotonic()), x_true, atol=1e-6)
    finally:
        sock.close()
        conn.close()
    return {"sent": n, "seen": seen, "taken": taken, "rejected": tel.rejected,
            "refused_states": refused_states}  # fmt: skip


# -------------------- security (tests/test_reliability_security.py)
LAND_MAIN, LAND_SUB = 4, 6
HOLD_MAIN, HOLD_SUB = 4, 3
KEY = bytes(range(32))


OTHER_KEY = bytes(range(5, 37))


def encoder(key: bytes | None, link_id: int = 3, sysid: int = 255, compid: int = 190):
    m = qp.MAVLink(None, sysid, compid)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    return m


def _dangerous_commands(m: qp.MAVLink) -> list[bytes]:
    """One of each command that would change the vehicle's state if applied."""
    cmds = [
        m.command_long_encode(1, 1, qp.MAV_CMD_DO_SET_MODE, 0, 1, LAND_MAIN, LAND_SUB, 0, 0, 0, 0),
        m.command_long_encode(1, 1, qp.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
        m.command_long_encode(1, 1, qp.MAV_CMD_DO_FLIGHTTERMINATION, 0, 1, 0, 0, 0, 0, 0, 0),
        m.command_int_encode(1, 1, 0, qp.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        m.param_set_encode(1, 1, b"COM_OF_LOSS_T", 7.0, 9),
        m.set_mode_encode(1, 1, (LAND_MAIN << 16) | (LAND_SUB << 24)),
        m.set_actuator_control_target_encode(0, 0, 1, 1, [0.9] * 4 + [0.0] * 4),
    ]
    return [bytes(c.pack(m)) for c in cmds]


def _forge(buf: bytes, donor: bytes, rng: random.Random) -> bytes:
    """A signed-looking packet with a valid CRC and a wrong signature: random signature bytes,
    or the signature block of another genuine packet transplanted."""
    b = bytearray(buf)
    if rng.random() < 0.5:
        b[-6:] = rng.randbytes(6)
    else:
        b[-13:] = donor[-13:]
    return bytes(b)


def _send_paced_counting(
    sock: socket.socket, dest, packets: list[bytes], counted, burst: int = 50
) -> None:
    """Send in bursts, each once the vehicle has counted the one before (``counted()``), so
    its socket buffer never overflows and each packet is seen. A fixed pause was not enough
    when the machine stalled the vehicle's thread: 188 of 10,000 were lost to the buffer."""
    base = counted()
    for i in range(0, len(packets), burst):
        for p in packets[i : i + burst]:
            sock.sendto(p, dest)
        deadline = time.monotonic() + 5.0
        while counted() - base < i and time.monotonic() < deadline:
            time.sleep(0.001)


def _command_state(vehicle) -> tuple:
    fc = vehicle.fc
    return (fc.mode.name, fc.armed, fc.terminated, fc.last_valid_u is None,
            float(vehicle.params.params["COM_OF_LOSS_T"]))  # fmt: skip


def _refused(vehicle) -> int:
    st = vehicle.links.links[0].stats
    return st.unsigned_refused + st.bad_signature_refused


def _attack_batch(n: int, seed: int) -> tuple[list[bytes], list[bytes]]:
    """``n`` bad packets (a quarter each unsigned, wrongly keyed, forged, replayed) and the
    legitimate originals the replays copy."""
    rng = random.Random(seed)
    legit = encoder(KEY, link_id=9)
    originals = _dangerous_commands(legit)
    unsigned, wrong = encoder(None), encoder(OTHER_KEY)
    out: list[bytes] = []
    while len(out) < n:
        kind = len(out) % 4
        if kind == 0:
            out.append(rng.choice(_dangerous_commands(unsigned)))
        elif kind == 1:
            out.append(rng.choice(_dangerous_commands(wrong)))
        elif kind == 2:
            genuine = _dangerous_commands(legit)
            out.append(_forge(rng.choice(genuine), rng.choice(genuine), rng))
        else:
            out.append(rng.choice(originals))
    return out, originals


def run_attack(n: int) -> dict[str, int]:
    """Send ``n`` bad commands; assert none applied; return the counts."""
    with running_vehicle(signing_key=KEY) as (vehicle, conn):
        dest = vehicle.links.links[0].local_address
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        attacker.bind(("127.0.0.1", 0))
        try:
            packets, originals = _attack_batch(n, seed=1)
            # The originals, once each, are legitimate (the vehicle applies the last one to
            # arrive); replays must not apply them again. Put the vehicle back in HOLD with a
            # newer legitimate command first so that a replay would show.
            legit = encoder(KEY, link_id=9)
            for p in originals[:1]:
                attacker.sendto(p, dest)
            drain(conn, time.monotonic() + 0.3)
            assert vehicle.fc.mode.name == "LAND"
            attacker.sendto(bytes(legit.command_long_encode(
                1, 1, qp.MAV_CMD_DO_SET_MODE, 0, 1, HOLD_MAIN, HOLD_SUB, 0, 0, 0, 0).pack(legit)),
                dest)  # fmt: skip
            drain(conn, time.monotonic() + 0.3)
            before, refused0 = _command_state(vehicle), _refused(vehicle)
            assert before == ("HOLD", True, False, True, 1.0)
            _send_paced_counting(attacker, dest, packets, lambda: _refused(vehicle))
            drain(conn, time.monotonic() + 0.5)
            # Every bad packet was seen and refused; none changed anything.
            assert _command_state(vehicle) == before
            assert _refused(vehicle) - refused0 == len(packets)
            return {"sent": len(packets), "refused": _refused(vehicle) - refused0,
                    "applied": 0 if _command_state(vehicle) == before else 1}  # fmt: skip
        finally:
            attacker.close()
