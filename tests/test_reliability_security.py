"""Security: signed links refuse forged, unsigned, wrongly keyed and replayed commands; key
files readable by others are refused; nothing listens beyond loopback unless asked.

The vehicle runs in a thread (tests.vehicle_support) or as ``quadpayload sim``; commands are
encoded by pymavlink and sent from real loopback sockets.
"""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import time
from pathlib import Path

import pytest

from benchmarks.trials_attack import (
    HOLD_MAIN,
    HOLD_SUB,
    KEY,
    LAND_MAIN,
    LAND_SUB,
    OTHER_KEY,
    encoder,
    run_attack,
)
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.bridge_harness import cli, stop_process
from tests.vehicle_support import drain, running_vehicle


def test_forged_unsigned_wrong_key_and_replayed_commands_are_never_applied():
    run_attack(2000)


@pytest.mark.slow
def test_ten_thousand_bad_commands_none_applied():
    run_attack(10_000)


def test_a_replay_from_another_source_port_is_refused():
    with running_vehicle(signing_key=KEY) as (vehicle, conn):
        dest = vehicle.links.links[0].local_address
        legit = encoder(KEY, link_id=9)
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
        legit = encoder(KEY, link_id=9)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            evil = encoder(OTHER_KEY, link_id=9)  # same stream key (link 9, 255/190)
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
