"""Signing and garbage: refused packets are counted, never applied, and never stop the vehicle."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from quadpayload.sim.vehicle.mavlink_link import parse_link_url
from quadpayload.sim.wire.dialect import mavlink as qp
from quadpayload.sim.wire.signing import LinkError, load_signing_key
from tests.vehicle_support import (
    HOVER,
    command,
    drain,
    free_udp_port,
    recv,
    running_vehicle,
    send_motor,
    set_mode,
    stream_for_vehicle_time,
    stream_motors,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def _sign(conn, key: bytes, link_id: int = 3) -> None:
    conn.setup_signing(key, sign_outgoing=True, link_id=link_id)


class TestSigning:
    def test_unsigned_wrong_and_replayed_commands_are_refused_signed_ones_applied(self):
        with running_vehicle(signing_key=KEY) as (vehicle, conn):
            # The vehicle signs what it sends; a client without the key still decodes it.
            unsigned_before = vehicle.links.links[0].stats.unsigned_refused
            ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=1.0)
            assert ack is None
            assert vehicle.links.links[0].stats.unsigned_refused > unsigned_before
            # Unsigned motor commands do not count towards the offboard stream.
            stream_motors(conn, [0.7] * 4, 1.5)
            assert vehicle.fc.last_valid_u is None
            # Wrong key.
            _sign(conn, OTHER_KEY)
            for _ in range(10):
                send_motor(conn, [0.7] * 4)
                drain(conn, time.monotonic() + 0.02)
            deadline = time.monotonic() + 3.0
            stats = vehicle.links.links[0].stats
            while stats.bad_signature_refused < 10 and time.monotonic() < deadline:
                drain(conn, time.monotonic() + 0.05)
            assert stats.bad_signature_refused == 10
            assert vehicle.fc.last_valid_u is None
            # Right key: applied.
            _sign(conn, KEY, link_id=4)
            stream_for_vehicle_time(conn, vehicle, 1.5, [0.7] * 4)
            send_motor(conn, [0.7] * 4)
            assert set_mode(conn, 6).result == qp.MAV_RESULT_ACCEPTED
            u = [0.71, 0.7, 0.7, 0.7]
            send_motor(conn, u)
            out = recv(
                conn,
                "ACTUATOR_OUTPUT_STATUS",
                1.0,
                lambda m: np.allclose(m.actuator[:4], u, atol=1e-6),
            )
            assert out is not None and out._signed
            # Replay: the same signed bytes again (old timestamp) are refused.
            msg = conn.mav.set_actuator_control_target_encode(0, 0, 1, 1, [0.9] * 4 + [0] * 4)
            buf = msg.pack(conn.mav)
            conn.write(buf)
            drain(conn, time.monotonic() + 0.1)
            before = vehicle.links.links[0].stats.bad_signature_refused
            send_motor(conn, u)  # a newer valid command first
            drain(conn, time.monotonic() + 0.1)
            for _ in range(5):
                conn.write(buf)
            deadline = time.monotonic() + 3.0
            while stats.bad_signature_refused - before < 5 and time.monotonic() < deadline:
                drain(conn, time.monotonic() + 0.05)
            assert stats.bad_signature_refused - before == 5
            assert np.allclose(vehicle.fc.last_valid_u, u)

    def test_key_file_forms(self, tmp_path):
        raw = tmp_path / "raw.key"
        raw.write_bytes(KEY)
        hexed = tmp_path / "hex.key"
        hexed.write_text(KEY.hex() + "\n")
        phrase = tmp_path / "phrase.key"
        phrase.write_text("correct horse\n")
        for p in (raw, hexed, phrase):
            p.chmod(0o600)
        assert load_signing_key(raw) == KEY
        assert load_signing_key(hexed) == KEY
        import hashlib

        assert load_signing_key(phrase) == hashlib.sha256(b"correct horse").digest()
        empty = tmp_path / "empty.key"
        empty.write_text("\n")
        empty.chmod(0o600)
        with pytest.raises(LinkError, match="empty"):
            load_signing_key(empty)


class TestGarbage:
    def test_random_bytes_and_mutated_packets_do_not_stop_heartbeats_or_change_state(self):
        rng = np.random.default_rng(11)
        with running_vehicle() as (vehicle, conn):
            hb0 = recv(conn, "HEARTBEAT", 2.0)
            sock = conn.port
            addr = vehicle.links.links[0].local_address
            # Valid packets that would change the state if they got through: disarm (forced),
            # set mode LAND, PARAM_SET. Mutate one payload byte each (CRC then fails).
            templates = [
                conn.mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
                conn.mav.command_long_encode(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0),
                conn.mav.param_set_encode(1, 1, b"QP_MASS_PAY", 0.5, 9),
            ]
            packets = [bytes(t.pack(conn.mav)) for t in templates]
            t_end = time.monotonic() + 2.0
            sent = 0
            while time.monotonic() < t_end:
                for _ in range(25):
                    kind = rng.integers(3)
                    if kind == 0:
                        data = rng.bytes(int(rng.integers(1, 300)))
                    else:
                        p = bytearray(packets[int(rng.integers(len(packets)))])
                        i = int(rng.integers(10, len(p) - 2))
                        p[i] ^= int(rng.integers(1, 256))
                        data = bytes(p)
                    sock.sendto(data, addr)
                    sent += 1
                drain(conn, time.monotonic() + 0.01)
            beats = 0
            while beats < 2:  # 1 Hz: a generous wait for each, so load does not fail it
                hb = recv(conn, "HEARTBEAT", 5.0)
                assert hb is not None, "heartbeats stopped"
                beats += 1
                assert hb.base_mode == hb0.base_mode and hb.custom_mode == hb0.custom_mode
            st = vehicle.links.links[0].stats
            assert st.bad_packets + st.junk_runs + st.unknown_packets > sent // 3
            status = recv(conn, "SYS_STATUS", 2.0)
            assert status.errors_comm > 0
            for _ in range(3):  # a request sent during the burst's backlog may be dropped
                conn.mav.param_request_read_send(1, 1, b"QP_MASS_PAY", -1)
                pv = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "QP_MASS_PAY")
                if pv is not None:
                    break
            assert pv.param_value == pytest.approx(0.05)
            assert vehicle.fc.armed

    def test_a_truncated_datagram_does_not_swallow_the_next_one(self):
        with running_vehicle() as (vehicle, conn):
            addr = vehicle.links.links[0].local_address
            whole = bytes(
                conn.mav.param_request_read_encode(1, 1, b"QP_CABLE_LEN", -1).pack(conn.mav)
            )
            conn.port.sendto(bytes([0xFD, 200]) + bytes(20), addr)  # claims 200 bytes
            conn.port.sendto(whole, addr)
            pv = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "QP_CABLE_LEN")
            assert pv is not None
            assert vehicle.links.links[0].stats.bad_packets >= 1

    def test_unknown_message_ids_are_counted(self):
        with running_vehicle() as (vehicle, conn):
            # A well-formed MAVLink 2 frame with an id no dialect defines.
            frame = bytearray([0xFD, 1, 0, 0, 0, 255, 190, 0x39, 0x30, 0x00, 0x2A, 0, 0])
            for _ in range(3):
                conn.port.sendto(bytes(frame), vehicle.links.links[0].local_address)
            drain(conn, time.monotonic() + 0.3)
            assert vehicle.links.links[0].stats.unknown_packets == 3

    def test_nan_in_commands_is_denied_not_a_crash(self):
        with running_vehicle() as (_, conn):
            ack = command(conn, qp.MAV_CMD_DO_SET_MODE, 1, math.nan, 0)
            assert ack.result in (qp.MAV_RESULT_DENIED, qp.MAV_RESULT_UNSUPPORTED)
            ack = command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, 30, math.nan)
            assert ack.result == qp.MAV_RESULT_DENIED
            assert recv(conn, "HEARTBEAT", 2.0) is not None


@pytest.mark.parametrize(
    ("url", "kind"),
    [
        ("udpout:127.0.0.1:14540", "udpout"),
        ("udpin:0.0.0.0:14540", "udpin"),
        ("udp:0.0.0.0:14540", "udpin"),
        ("tcpin:127.0.0.1:5760", "tcpin"),
        ("tcp:127.0.0.1:5760", "tcp"),
        ("/dev/ttyACM0:921600", "serial"),
        ("serial:/dev/ttyUSB0", "serial"),
    ],
)
def test_link_urls(url, kind):
    assert parse_link_url(url).kind == kind


@pytest.mark.parametrize(
    "url",
    [
        "udpout:127.0.0.1",
        "foo:1:2",
        "udpout:127.0.0.1:99999",
        "serial:",
        "udpin:h:x",
        "udpout:127.0.0.1:14550?mode=loud",
    ],
)
def test_bad_link_urls_say_what_is_expected(url):
    with pytest.raises(LinkError):
        parse_link_url(url)


def test_tcp_server_link_serves_a_pymavlink_client():
    from quadpayload.sim.vehicle.runtime import VehicleConfig
    from tests.vehicle_support import client, free_tcp_port

    port = free_tcp_port()
    import threading

    from quadpayload.sim.vehicle.runtime import VehicleRuntime

    vehicle = VehicleRuntime(VehicleConfig(links=(f"tcpin:127.0.0.1:{port}",), spawn=HOVER))
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        conn = client(f"tcp:127.0.0.1:{port}")
        assert recv(conn, "HEARTBEAT", 5.0) is not None
        ack = command(conn, qp.MAV_CMD_DO_SET_SERVO)
        assert ack.result == qp.MAV_RESULT_UNSUPPORTED
        conn.close()
    finally:
        vehicle.stop()
        thread.join(5.0)


def test_serial_link_over_a_pty():
    import os
    import select
    import threading

    from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
    from tests.vehicle_support import client

    master, slave = os.openpty()
    vehicle = VehicleRuntime(
        VehicleConfig(links=(f"serial:{os.ttyname(slave)}:115200",), spawn=HOVER)
    )
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        conn = client(f"udpin:127.0.0.1:{free_udp_port()}")  # only for its parser
        hb = None
        deadline = time.monotonic() + 5.0
        while hb is None and time.monotonic() < deadline:
            r, _, _ = select.select([master], [], [], 0.2)
            if r:
                for m in conn.mav.parse_buffer(os.read(master, 4096)) or []:
                    if m.get_type() == "HEARTBEAT":
                        hb = m
        assert hb is not None and hb.autopilot == qp.MAV_AUTOPILOT_PX4
        conn.close()
    finally:
        vehicle.stop()
        thread.join(5.0)
        os.close(master)
        os.close(slave)
