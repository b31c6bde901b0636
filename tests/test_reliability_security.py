"""Security: signed links refuse forged, unsigned, wrongly keyed and replayed commands; key
files readable by others are refused; nothing listens beyond loopback unless asked.

The vehicle runs in a thread (tests.vehicle_support) or as ``quadpayload sim``; commands are
encoded by pymavlink and sent from real loopback sockets.
"""

from __future__ import annotations

import os
import random
import socket
import stat
import subprocess
import time
from pathlib import Path

import pytest

from quadpayload.sim.wire.dialect import mavlink as qp
from tests.bridge_harness import cli, stop_process
from tests.vehicle_support import drain, running_vehicle

KEY = bytes(range(32))
OTHER_KEY = bytes(range(5, 37))
LAND_MAIN, LAND_SUB = 4, 6
HOLD_MAIN, HOLD_SUB = 4, 3


def _encoder(key: bytes | None, link_id: int = 3, sysid: int = 255, compid: int = 190):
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


def _send_paced(sock: socket.socket, dest, packets: list[bytes], counted, burst: int = 50) -> None:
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


def _state(vehicle) -> tuple:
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
    legit = _encoder(KEY, link_id=9)
    originals = _dangerous_commands(legit)
    unsigned, wrong = _encoder(None), _encoder(OTHER_KEY)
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


def _run_attack(n: int) -> dict[str, int]:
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
            legit = _encoder(KEY, link_id=9)
            for p in originals[:1]:
                attacker.sendto(p, dest)
            drain(conn, time.monotonic() + 0.3)
            assert vehicle.fc.mode.name == "LAND"
            attacker.sendto(bytes(legit.command_long_encode(
                1, 1, qp.MAV_CMD_DO_SET_MODE, 0, 1, HOLD_MAIN, HOLD_SUB, 0, 0, 0, 0).pack(legit)),
                dest)  # fmt: skip
            drain(conn, time.monotonic() + 0.3)
            before, refused0 = _state(vehicle), _refused(vehicle)
            assert before == ("HOLD", True, False, True, 1.0)
            _send_paced(attacker, dest, packets, lambda: _refused(vehicle))
            drain(conn, time.monotonic() + 0.5)
            # Every bad packet was seen and refused; none changed anything.
            assert _state(vehicle) == before
            assert _refused(vehicle) - refused0 == len(packets)
            return {"sent": len(packets), "refused": _refused(vehicle) - refused0,
                    "applied": 0 if _state(vehicle) == before else 1}  # fmt: skip
        finally:
            attacker.close()


def test_forged_unsigned_wrong_key_and_replayed_commands_are_never_applied():
    _run_attack(2000)


@pytest.mark.slow
def test_ten_thousand_bad_commands_none_applied():
    _run_attack(10_000)


def test_a_replay_from_another_source_port_is_refused():
    with running_vehicle(signing_key=KEY) as (vehicle, conn):
        dest = vehicle.links.links[0].local_address
        legit = _encoder(KEY, link_id=9)
        land = bytes(
            legit.command_long_encode(
                1, 1, qp.MAV_CMD_DO_SET_MODE, 0, 1, LAND_MAIN, LAND_SUB, 0, 0, 0, 0
            ).pack(legit)
        )
        hold = bytes(
            legit.command_long_encode(
                1, 1, qp.MAV_CMD_DO_SET_MODE, 0, 1, HOLD_MAIN, HOLD_SUB, 0, 0, 0, 0
            ).pack(legit)
        )
        a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        try:
            a.sendto(land, dest)
            drain(conn, time.monotonic() + 0.3)
            a.sendto(hold, dest)
            drain(conn, time.monotonic() + 0.3)
            assert vehicle.fc.mode.name == "HOLD"
            b.sendto(land, dest)  # the captured LAND, from a fresh port
            drain(conn, time.monotonic() + 0.3)
            assert vehicle.fc.mode.name == "HOLD"
        finally:
            a.close()
            b.close()


def test_a_forged_future_timestamp_does_not_lock_out_the_legitimate_sender():
    with running_vehicle(signing_key=KEY) as (vehicle, conn):
        dest = vehicle.links.links[0].local_address
        legit = _encoder(KEY, link_id=9)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            evil = _encoder(OTHER_KEY, link_id=9)  # same stream key (link 9, 255/190)
            evil.signing.timestamp += 100_000 * 3600  # an hour ahead
            hold = evil.command_long_encode(1, 1, qp.MAV_CMD_DO_SET_MODE, 0, 1, HOLD_MAIN,
                                            HOLD_SUB, 0, 0, 0, 0)  # fmt: skip
            sock.sendto(bytes(hold.pack(evil)), dest)
            drain(conn, time.monotonic() + 0.2)
            land = legit.command_long_encode(1, 1, qp.MAV_CMD_DO_SET_MODE, 0, 1, LAND_MAIN,
                                             LAND_SUB, 0, 0, 0, 0)  # fmt: skip
            sock.sendto(bytes(land.pack(legit)), dest)
            drain(conn, time.monotonic() + 0.3)
            assert vehicle.fc.mode.name == "LAND", "the legitimate command was refused"
        finally:
            sock.close()


# ---------------------------------------------------------------------------- key files
def _key_file(tmp_path: Path, mode: int) -> Path:
    p = tmp_path / f"key_{mode:o}"
    p.write_bytes(KEY)
    p.chmod(mode)
    return p


def test_a_key_file_of_mode_0600_is_accepted_by_vehicle_and_bridge(tmp_path):
    from quadpayload.bridge.flight.outputs import load_signing_key_file
    from quadpayload.sim.wire.signing import (
        load_signing_key,  # what ``sim --signing-key`` calls
    )

    p = _key_file(tmp_path, 0o600)
    assert load_signing_key_file(p) == KEY
    assert load_signing_key(p) == KEY


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604])
def test_the_vehicle_refuses_a_key_file_readable_by_others(tmp_path, mode):
    from quadpayload.sim.wire.signing import (  # what ``sim --signing-key`` calls
        LinkError,
        load_signing_key,
    )

    with pytest.raises(LinkError, match="chmod 600"):
        load_signing_key(_key_file(tmp_path, mode))


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604])
def test_the_bridge_refuses_a_key_file_readable_by_others(tmp_path, mode):
    from quadpayload.bridge.flight.outputs import SigningKeyError, load_signing_key_file

    p = _key_file(tmp_path, mode)
    assert stat.S_IMODE(p.stat().st_mode) == mode
    with pytest.raises(SigningKeyError, match="chmod 600"):
        load_signing_key_file(p)


# ---------------------------------------------------------------------------- listeners
def _socket_inodes(pid: int) -> set[int]:
    out = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def _hex_addr(text: str) -> tuple[str, int]:
    host, port = text.split(":")
    if len(host) == 8:
        ip = socket.inet_ntop(socket.AF_INET, bytes.fromhex(host)[::-1])
    else:
        raw = bytes.fromhex(host)
        ip = socket.inet_ntop(
            socket.AF_INET6, b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
        )
    return ip, int(port, 16)


def listening_addresses(pid: int) -> list[tuple[str, str, int]]:
    """(protocol, address, port) of every UDP socket and listening TCP socket of ``pid``."""
    inodes = _socket_inodes(pid)
    found = []
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        lines = Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]
        for line in lines:
            f = line.split()
            if int(f[9]) not in inodes:
                continue
            if proto.startswith("tcp") and f[3] != "0A":  # only LISTEN
                continue
            ip, port = _hex_addr(f[1])
            found.append((proto, ip, port))
    return found


def _is_loopback(ip: str) -> bool:
    return ip.startswith("127.") or ip == "::1"


def _sockets_of(args: list[str], settle_s: float = 3.0, limit_s: float = 30.0):
    """Start ``args``, wait until it has sockets and they stop changing; return them."""
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        end, seen, stable_since = time.monotonic() + limit_s, None, time.monotonic()
        while time.monotonic() < end and proc.poll() is None:
            now = listening_addresses(proc.pid)
            if now != seen:
                seen, stable_since = now, time.monotonic()
            elif seen and time.monotonic() - stable_since > settle_s:
                break
            time.sleep(0.2)
        return seen or [], proc
    finally:
        stop_process(proc)


def test_the_vehicle_in_its_default_configuration_binds_loopback_only():
    found, proc = _sockets_of(cli("sim", "--duration", "30"), settle_s=2.0)
    assert found, f"no sockets seen (exit {proc.returncode}: {proc.stderr.read()[-300:]})"
    beyond = [f for f in found if not _is_loopback(f[1])]
    assert not beyond, f"bound beyond loopback: {beyond}"


def test_the_bridge_in_its_default_configuration_binds_loopback_only(tmp_path):
    found, proc = _sockets_of(cli("fly", "--heartbeat-timeout", "20", "--log", str(tmp_path)),
                              settle_s=2.0)  # fmt: skip
    err = proc.stderr.read() if proc.stderr else ""
    if not found and "in use" in err:
        pytest.skip("port 14540 is in use by another process on this machine")
    assert found, f"no sockets seen: {err[-300:]}"
    beyond = [f for f in found if not _is_loopback(f[1])]
    assert not beyond, f"bound beyond loopback: {beyond}"


def test_unsigned_junk_from_many_ports_does_not_open_telemetry_streams():
    with running_vehicle(signing_key=KEY) as (vehicle, conn):
        dest = vehicle.links.links[0].local_address
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(20)]
        try:
            for s in socks:
                s.bind(("127.0.0.1", 0))
                s.sendto(b"\xfd\x00junk", dest)
            drain(conn, time.monotonic() + 0.3)
            assert len(vehicle.links.links[0].channels) == 1
        finally:
            for s in socks:
                s.close()
