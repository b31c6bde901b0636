"""The ``qp_udp`` python-can interface: CAN frames between processes over loopback UDP.

Real sockets on 127.0.0.1, real child processes, real python-can, dronecan and the project's
DroneCAN ends; every wait is bounded.
"""

from __future__ import annotations

import json
import random
import select
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.can_probe import free_port_range
from quadpayload.bridge.flight.outputs_can import CanMotorOutput
from quadpayload.firmware_params import Airframe, QuadPayloadError
from quadpayload.sim.vehicle.can_esc import EscBus
from quadpayload.sim.wire.can_udp import (
    DEFAULT_PARTICIPANTS,
    MAGIC,
    UdpLoopbackBus,
    UdpLoopbackConfigError,
    UdpLoopbackError,
    decode_frame,
    encode_frame,
    parse_channel,
)
from quadpayload.sim.wire.dronecan import CanBusConfigError

ROOT = Path(__file__).resolve().parents[1]
HEADER = struct.Struct("!BBIB")


@pytest.fixture
def channel() -> str:
    """A two-participant channel on free ports."""
    base = free_port_range(2)
    return f"127.0.0.1:{base}-{base + 1}"


def qp_bus(channel: str, **kwargs) -> can.BusABC:
    return can.Bus(interface="qp_udp", channel=channel, **kwargs)


def recv_n(bus: can.BusABC, n: int, timeout_s: float = 5.0) -> list[can.Message]:
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        m = bus.recv(timeout=0.05)
        if m is not None:
            got.append(m)
    return got


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_remote_frame == b.is_remote_frame
        and a.is_error_frame == b.is_error_frame
        and a.is_fd == b.is_fd
        and a.bitrate_switch == b.bitrate_switch
        and a.error_state_indicator == b.error_state_indicator
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


def run_child(code: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


def finish(child: subprocess.Popen, timeout_s: float = 30.0) -> tuple[str, str]:
    try:
        out, err = child.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        child.kill()
        out, err = child.communicate(timeout=10)
        pytest.fail(f"child process did not finish: {err}")
    assert child.returncode == 0, err
    return out, err


# Frames python-can can hold, valid on a classic or FD bus.
_FD_LENGTHS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]


@st.composite
def frames(draw) -> can.Message:
    extended = draw(st.booleans())
    can_id = draw(st.integers(0, (1 << 29) - 1 if extended else 0x7FF))
    kind = draw(st.sampled_from(["data", "remote", "error", "fd"]))
    if kind == "remote":
        return can.Message(arbitration_id=can_id, is_extended_id=extended, is_remote_frame=True,
                           dlc=draw(st.integers(0, 8)))  # fmt: skip
    if kind == "fd":
        n = draw(st.sampled_from(_FD_LENGTHS))
        return can.Message(arbitration_id=can_id, is_extended_id=extended, is_fd=True,
                           bitrate_switch=draw(st.booleans()),
                           error_state_indicator=draw(st.booleans()),
                           data=draw(st.binary(min_size=n, max_size=n)))  # fmt: skip
    return can.Message(arbitration_id=can_id, is_extended_id=extended,
                       is_error_frame=kind == "error",
                       data=draw(st.binary(max_size=8)))  # fmt: skip


def random_frame(rng: random.Random) -> can.Message:
    """Any kind of frame but a remote frame with id 0x7FF (the echo child's stop signal)."""
    extended = rng.random() < 0.5
    can_id = rng.randrange(1 << 29) if extended else rng.randrange(0x7FF)
    kind = rng.choice(["data", "remote", "error", "fd"])
    if kind == "remote":
        return can.Message(arbitration_id=can_id, is_extended_id=extended, is_remote_frame=True,
                           dlc=rng.randint(0, 8))  # fmt: skip
    n = rng.choice(_FD_LENGTHS) if kind == "fd" else rng.randint(0, 8)
    brs = kind == "fd" and rng.random() < 0.5
    return can.Message(arbitration_id=can_id, is_extended_id=extended, is_fd=kind == "fd",
                       is_error_frame=kind == "error", bitrate_switch=brs,
                       data=rng.randbytes(n))  # fmt: skip


class TestChannel:
    @pytest.mark.parametrize(
        ("text", "host", "first", "last"),
        [
            ("15000", "127.0.0.1", 15000, 15000 + DEFAULT_PARTICIPANTS - 1),
            (15000, "127.0.0.1", 15000, 15003),
            ("15000-15001", "127.0.0.1", 15000, 15001),
            ("127.0.0.1:15000-15007", "127.0.0.1", 15000, 15007),
            ("127.0.0.2:16000", "127.0.0.2", 16000, 16003),
            ("localhost:16000-16002", "127.0.0.1", 16000, 16002),
            ("[::1]:16000-16001", "::1", 16000, 16001),
            (" 16000-16001 ", "127.0.0.1", 16000, 16001),
        ],
    )
    def test_syntax(self, text, host, first, last):
        ch = parse_channel(text)
        assert (ch.host, ch.first_port, ch.last_port) == (host, first, last)
        assert parse_channel(str(ch)) == ch  # the canonical form reads back

    @pytest.mark.parametrize(
        "text",
        [
            "10.0.0.1:15000",
            "0.0.0.0:15000",
            "192.168.1.20:15000-15003",
            "224.0.0.1:15000",
            "[::]:15000",
            "[2001:db8::1]:15000",
            "example.org:15000",
        ],
    )
    def test_a_non_loopback_host_is_refused(self, text):
        with pytest.raises(UdpLoopbackConfigError, match="not a loopback address") as err:
            qp_bus(text)
        assert isinstance(err.value, QuadPayloadError)
        assert isinstance(err.value, can.CanInitializationError)
        # and through the project's DroneCAN ends, as their own configuration error
        with pytest.raises(CanBusConfigError, match="loopback"):
            EscBus("qp_udp", text, node_id=20)

    @pytest.mark.parametrize(
        ("text", "match"),
        [
            ("", "not a UDP port"),
            ("abc", "not a UDP port"),
            ("0", "not a UDP port"),
            ("70000", "not a UDP port"),
            ("15000-", "not a UDP port"),
            ("15000-14000", "2..64"),
            ("15000-15000", "2..64"),
            ("15000-15100", "2..64"),
            ("[::1:15000", r"\[::1\]:PORT"),
            ("65535", "2..64"),
        ],
    )
    def test_malformed_channels_say_how_to_write_one(self, text, match):
        with pytest.raises(UdpLoopbackConfigError, match=match):
            parse_channel(text)

    def test_non_text_channel_is_refused(self):
        with pytest.raises(UdpLoopbackConfigError, match="text like"):
            parse_channel(1.5)

    def test_every_participant_takes_its_own_port_and_a_full_range_is_refused(self, channel):
        with qp_bus(channel) as a, qp_bus(channel) as b:
            ch = parse_channel(channel)
            assert {a.port, b.port} == set(ch.ports)
            with pytest.raises(UdpLoopbackConfigError, match="all 2 ports are taken"):
                qp_bus(channel)
        with qp_bus(channel) as c:  # shut down buses give their ports back
            assert c.port == ch.first_port


class TestFrames:
    @settings(max_examples=400, deadline=None)
    @given(msg=frames())
    def test_every_valid_frame_round_trips(self, msg):
        datagram = encode_frame(msg)
        length = msg.dlc if msg.is_remote_frame else len(msg.data)
        assert len(datagram) == 7 + (0 if msg.is_remote_frame else length)  # compact
        assert same_frame(decode_frame(datagram), msg)

    @pytest.mark.parametrize(
        "msg",
        [
            can.Message(arbitration_id=0x800, is_extended_id=False),
            can.Message(arbitration_id=1 << 29, is_extended_id=True),
            can.Message(arbitration_id=1, data=bytes(9)),
            can.Message(arbitration_id=1, data=bytes(10), is_fd=True),
            can.Message(arbitration_id=1, is_remote_frame=True, dlc=9),
            can.Message(arbitration_id=1, bitrate_switch=True),
        ],
    )
    def test_an_invalid_frame_is_not_sent(self, msg, channel):
        with qp_bus(channel) as a, qp_bus(channel) as b:
            with pytest.raises(UdpLoopbackError, match="cannot send"):
                a.send(msg)
            assert a.frames_sent == 0
            assert b.recv(timeout=0.1) is None


class TestTwoProcesses:
    ECHO = """
import sys, time, can
bus = can.Bus(interface="qp_udp", channel=sys.argv[1])
bus.send(can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b"ready"))
echoed = 0
deadline = time.monotonic() + 60
while time.monotonic() < deadline:
    m = bus.recv(timeout=0.5)
    if m is None:
        continue
    if m.arbitration_id == 0x7FF and not m.is_extended_id and m.is_remote_frame:
        break
    bus.send(m)
    echoed += 1
print(echoed, bus.frames_received, bus.malformed, bus.dropped)
bus.shutdown()
"""

    def test_frames_go_both_ways_whole_and_in_order(self, channel):
        rng = random.Random(7)
        with qp_bus(channel) as bus:
            child = run_child(self.ECHO, channel)
            try:
                (ready,) = recv_n(bus, 1, timeout_s=20.0)
                assert bytes(ready.data) == b"ready" and ready.arbitration_id == 0x1ABCDEF
                sent: list[can.Message] = []
                got: list[can.Message] = []
                for _ in range(60):  # bursts of 1..60 frames, then collect the echoes
                    burst = [random_frame(rng) for _ in range(rng.randint(1, 60))]
                    for m in burst:
                        bus.send(m)
                    sent += burst
                    got += recv_n(bus, len(sent) - len(got))
                bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False,
                                     is_remote_frame=True))  # fmt: skip
                out, _ = finish(child)
            finally:
                if child.poll() is None:
                    child.kill()
                    child.communicate(timeout=10)
        echoed, child_received, child_malformed, child_dropped = map(int, out.split())
        assert len(sent) > 1000
        assert echoed == len(sent) and child_received == len(sent) + 1
        assert len(got) == len(sent)
        mismatched = [i for i, (a, b) in enumerate(zip(sent, got, strict=True))
                      if not same_frame(a, b)]  # fmt: skip
        assert mismatched == [], f"first mismatch at frame {mismatched[:1]}"
        assert all(m.is_rx and m.channel == str(parse_channel(channel)) for m in got)
        assert child_malformed == 0 and child_dropped == 0
        assert bus.malformed == 0 and bus.frames_received == len(sent) + 1

    ESC = """
import json, sys, time
from quadpayload.sim.vehicle.can_esc import EscBus
n = int(sys.argv[2])
got = []
with EscBus("qp_udp", sys.argv[1], node_id=20) as esc:
    esc.publish_status([0.0, 0.0, 0.0, 0.0])  # present on the bus
    deadline = time.monotonic() + 60
    next_status = time.monotonic() + 0.5
    while len(got) < n and time.monotonic() < deadline:
        cmds = esc.poll()
        got += [[round(x * 8191) for x in u] for u in cmds]
        if cmds:
            esc.publish_status(cmds[-1] * 1000.0)
        elif time.monotonic() > next_status:
            next_status = time.monotonic() + 0.5
            esc.publish_status(esc.last_command * 1000.0 if got else [0.0] * 4)
        else:
            time.sleep(0.0005)
    print(json.dumps({"commands": got, "errors": esc.errors, "ignored": esc.ignored,
                      "bus_malformed": esc.bus.malformed, "bus_dropped": esc.bus.dropped}))
"""

    def test_esc_bus_and_can_motor_output_across_two_processes(self, channel):
        rng = np.random.default_rng(3)
        sent = rng.uniform(0.0, 1.0, size=(600, 4))
        sent[:3] = [[0, 0, 0, 0], [1, 1, 1, 1], [0.7, 0.7, 0.7, 0.7]]
        airframe = Airframe.paper()
        with CanMotorOutput("qp_udp", channel, node_id=1, airframe=airframe,
                            esc_node_id=20) as out:  # fmt: skip
            child = run_child(self.ESC, channel, str(len(sent)))
            try:
                deadline = time.monotonic() + 20.0
                while out.status() is None and time.monotonic() < deadline:
                    time.sleep(0.005)
                assert out.status() is not None, "the ESC process never reported"
                period = 1.0 / 500  # a bridge at 500 Hz
                t_next = time.monotonic()
                for u in sent:
                    assert out.send(u)
                    t_next += period
                    while time.monotonic() < t_next:
                        out.status()  # reads the ESCs' replies as they come
                        time.sleep(0.0002)
                out_json, _ = finish(child)
                deadline = time.monotonic() + 2.0
                omega = out.status()
                while time.monotonic() < deadline and not np.allclose(
                    omega, np.round(sent[-1] * 8191) / 8191 * 1000.0, atol=0.2
                ):
                    omega = out.status()
            finally:
                if child.poll() is None:
                    child.kill()
                    child.communicate(timeout=10)
        report = json.loads(out_json)
        # every command arrived, in order, exactly as quantized
        assert report["commands"] == np.round(sent * 8191).astype(int).tolist()
        assert report["errors"] == 0 and report["bus_malformed"] == 0
        assert report["bus_dropped"] == 0
        assert report["ignored"] >= 1  # the bridge's NodeStatus
        # and the ESCs' esc.Status came back: rpm is an integer, so within half an rpm
        want = np.round(sent[-1] * 8191) / 8191 * 1000.0
        np.testing.assert_allclose(omega, want, rtol=0, atol=np.pi / 60 + 1e-9)
        assert out.errors == 0 and out.tx_errors == 0


class TestRefusals:
    def _raw(self, host: str, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((host, port))
        return s

    def test_malformed_datagrams_are_counted_and_never_delivered(self):
        base = free_port_range(2)
        channel = f"127.0.0.1:{base}-{base + 1}"
        bad = [
            (b"", "short"),
            (bytes([MAGIC, 1, 0]), "short"),
            (bytes.fromhex("fd09000001010000000000000000000000000000"), "bad_magic"),  # MAVLink
            (HEADER.pack(MAGIC, 0x41, 5, 0), "bad_flags"),  # reserved bit
            (HEADER.pack(MAGIC, 0x10, 5, 0), "bad_flags"),  # BRS on a classic frame
            (HEADER.pack(MAGIC, 0x0A, 5, 0), "bad_flags"),  # remote FD frame
            (HEADER.pack(MAGIC, 0x06, 5, 0), "bad_flags"),  # remote error frame
            (HEADER.pack(MAGIC, 0x00, 0x800, 0), "bad_id"),  # 12 bits in an 11-bit id
            (HEADER.pack(MAGIC, 0x01, 1 << 29, 0), "bad_id"),
            (HEADER.pack(MAGIC, 0x01, 5, 8) + bytes(7), "bad_length"),  # one byte short
            (HEADER.pack(MAGIC, 0x01, 5, 2) + bytes(3), "bad_length"),  # one byte too many
            (HEADER.pack(MAGIC, 0x01, 5, 9) + bytes(9), "bad_length"),  # classic > 8
            (HEADER.pack(MAGIC, 0x09, 5, 10) + bytes(10), "bad_length"),  # no FD length
            (HEADER.pack(MAGIC, 0x03, 5, 9), "bad_length"),  # remote DLC > 8
            (HEADER.pack(MAGIC, 0x03, 5, 1) + b"x", "bad_length"),  # remote with data
            (HEADER.pack(MAGIC, 0x09, 5, 64) + bytes(200), "bad_length"),  # oversized
        ]
        with qp_bus(channel) as bus, self._raw("127.0.0.1", base + 1) as peer:
            assert bus.port == base
            for i, (datagram, _) in enumerate(bad):
                peer.sendto(datagram, ("127.0.0.1", base))
                good = can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=[i])
                peer.sendto(encode_frame(good), ("127.0.0.1", base))
            got = recv_n(bus, len(bad))
            assert bus.recv(timeout=0.2) is None
            assert [m.arbitration_id for m in got] == [0x100 + i for i in range(len(bad))]
            assert [bytes(m.data) for m in got] == [bytes([i]) for i in range(len(bad))]
            assert bus.malformed == len(bad)
            assert bus.malformed_counts == Counter(reason for _, reason in bad)

    def test_frames_from_outside_the_channel_are_refused(self):
        base = free_port_range(3)
        channel = f"127.0.0.1:{base}-{base + 1}"  # base + 2 is outside the channel
        frame = encode_frame(can.Message(arbitration_id=0x123, data=b"x"))
        with (
            qp_bus(channel) as bus,
            self._raw("127.0.0.1", base + 2) as outsider,
            self._raw("127.0.0.2", base + 1) as other_host,  # the right port, another address
        ):
            outsider.sendto(frame, ("127.0.0.1", bus.port))
            other_host.sendto(frame, ("127.0.0.1", bus.port))
            assert bus.recv(timeout=0.3) is None
            assert bus.malformed_counts == Counter(foreign_sender=2)

    def test_corrupted_command_datagrams_never_reach_the_esc_bus(self):
        """Every truncation and a wrong magic or length byte of a RawCommand frame is refused
        by the interface; the intact frame, sent last, is the one command that arrives."""
        from quadpayload.sim.wire.dronecan import (
            PRIORITY_COMMAND,
            RAW_COMMAND,
            encode_raw_command,
            message_can_id,
            transfer_frames,
        )

        base = free_port_range(2)
        channel = f"127.0.0.1:{base}-{base + 1}"
        can_id = message_can_id(RAW_COMMAND.dtid, 1, PRIORITY_COMMAND)
        (data,) = transfer_frames(encode_raw_command([8191, 0, 4096, 1]), RAW_COMMAND, 0)
        good = encode_frame(can.Message(arbitration_id=can_id, data=data))
        corrupted = [good[:k] for k in range(len(good))]
        corrupted += [bytes([0x50]) + good[1:], good[:6] + bytes([7]) + good[7:]]
        with EscBus("qp_udp", channel, node_id=20) as esc, self._raw("127.0.0.1", base + 1) as p:
            for datagram in [*corrupted, good]:
                p.sendto(datagram, ("127.0.0.1", base))
            got: list = []
            deadline = time.monotonic() + 2.0
            while not got and time.monotonic() < deadline:
                got = esc.poll()
            assert len(got) == 1
            np.testing.assert_array_equal(got[0], np.array([8191, 0, 4096, 1]) / 8191)
            assert esc.bus.malformed == len(corrupted)
            assert esc.errors == 0 and esc.commands_received == 1


class TestBusBehaviour:
    def test_three_participants_each_frame_reaches_every_other_one_once(self):
        base = free_port_range(3)
        channel = f"{base}-{base + 2}"
        with qp_bus(channel) as a, qp_bus(channel) as b, qp_bus(channel) as c:
            for i, sender in enumerate((a, b, c)):
                sender.send(can.Message(arbitration_id=i, data=[i]))
            for bus, others in ((a, {1, 2}), (b, {0, 2}), (c, {0, 1})):
                got = recv_n(bus, 2)
                assert {m.arbitration_id for m in got} == others
                assert bus.recv(timeout=0.1) is None  # not its own, and nothing twice

    def test_receive_own_messages(self, channel):
        with qp_bus(channel, receive_own_messages=True) as a, qp_bus(channel) as b:
            a.send(can.Message(arbitration_id=9, data=b"me"))
            own = a.recv(timeout=1.0)
            assert own is not None and bytes(own.data) == b"me" and not own.is_rx
            assert bytes(b.recv(timeout=1.0).data) == b"me"

    def test_listen_only_refuses_to_send(self, channel):
        with qp_bus(channel) as a, qp_bus(channel) as b:
            a.state = can.BusState.PASSIVE
            with pytest.raises(UdpLoopbackError, match="listen-only"):
                a.send(can.Message(arbitration_id=1))
            a.state = can.BusState.ACTIVE
            a.send(can.Message(arbitration_id=1))
            assert b.recv(timeout=1.0) is not None
            with pytest.raises(UdpLoopbackError):
                a.state = can.BusState.ERROR

    def test_fileno_is_readable_when_a_frame_waits(self, channel):
        with qp_bus(channel) as a, qp_bus(channel) as b:
            assert select.select([b.fileno()], [], [], 0.05)[0] == []
            a.send(can.Message(arbitration_id=2))
            assert select.select([b.fileno()], [], [], 1.0)[0] == [b.fileno()]
            assert b.recv(timeout=0) is not None

    def test_recv_timeout_is_honoured(self, channel):
        with qp_bus(channel) as a:
            t0 = time.monotonic()
            assert a.recv(timeout=0.2) is None
            # waited its timeout (a lower bound: load only lengthens it); an ignored timeout
            # would block for ever, which the None above already rules out
            assert time.monotonic() - t0 >= 0.19
            assert a.recv(timeout=0) is None

    def test_filters_apply(self, channel):
        with qp_bus(channel, can_filters=[{"can_id": 0x10, "can_mask": 0x7F0}]) as a:
            with qp_bus(channel) as b:
                for can_id in (0x20, 0x12, 0x30):
                    b.send(can.Message(arbitration_id=can_id, is_extended_id=False))
                assert [m.arbitration_id for m in recv_n(a, 1)] == [0x12]
                assert a.recv(timeout=0.1) is None

    def test_a_shut_down_bus_refuses_use(self, channel):
        a = qp_bus(channel)
        a.shutdown()
        a.shutdown()
        with pytest.raises(can.CanOperationError, match="shut down"):
            a.send(can.Message(arbitration_id=1))
        with pytest.raises(can.CanOperationError, match="shut down"):
            a.recv(timeout=0)

    def test_a_participant_that_stops_reading_blocks_nobody_and_counts_its_drops(self):
        base = free_port_range(2)
        channel = f"{base}-{base + 1}"
        with qp_bus(channel, rcvbuf_bytes=4096) as slow, qp_bus(channel) as fast:
            if not slow.reports_drops:
                pytest.skip("the kernel does not report receive-buffer drops")
            n = 3000
            for i in range(n):
                # timeout=0: a send that would wait for the slow reader raises at once
                fast.send(can.Message(arbitration_id=1, data=struct.pack("<I", i)), timeout=0)
            assert fast.frames_sent == n
            got = []
            while (m := slow.recv(timeout=0.2)) is not None:
                got.append(struct.unpack("<I", m.data)[0])
            assert 0 < len(got) < n
            assert got == sorted(got)  # what arrives is in order
            # the kernel reports the drops with the next datagram it queues
            fast.send(can.Message(arbitration_id=1, data=struct.pack("<I", n)))
            assert struct.unpack("<I", slow.recv(timeout=1.0).data)[0] == n
            assert slow.dropped == n - len(got)


@pytest.mark.filterwarnings("ignore:The 'bustype' argument:DeprecationWarning")
class TestWithADronecanNode:
    """dronecan's own python-can driver on qp_udp, with no workaround."""

    def test_dronecan_node_reads_our_commands_and_drives_our_escs(self):
        import dronecan  # a dependency: never skipped
        from dronecan.driver.python_can import PythonCAN

        base = free_port_range(3)
        channel = f"{base}-{base + 2}"
        driver = PythonCAN(channel, bustype="qp_udp", bitrate=1_000_000)
        node = dronecan.node.Node(driver, node_id=30)
        try:
            with (
                CanMotorOutput("qp_udp", channel, node_id=1) as out,
                EscBus("qp_udp", channel, node_id=20, command_node_id=30) as esc,
            ):
                seen: list[list[int]] = []
                node.add_handler(dronecan.uavcan.equipment.esc.RawCommand,
                                 lambda e: seen.append(list(e.message.cmd)))  # fmt: skip
                out.send([0.1, 0.2, 0.3, 0.4])
                deadline = time.monotonic() + 3.0
                while not seen and time.monotonic() < deadline:
                    node.spin(0)
                assert seen == [[819, 1638, 2457, 3276]]
                assert esc.poll() == [] and esc.errors == 1  # node 1 is not its commander
                cmd = [100, 8191, 0, 4096, 5, 6, 7, 8]  # eight outputs: a 3-frame transfer
                node.broadcast(dronecan.uavcan.equipment.esc.RawCommand(cmd=cmd), priority=5)
                got: list = []
                deadline = time.monotonic() + 3.0
                while not got and time.monotonic() < deadline:
                    node.spin(0)
                    got = esc.poll()
                assert len(got) == 1
                np.testing.assert_array_equal(got[0], np.array(cmd[:4]) / 8191)
        finally:
            node.close()


def test_python_can_finds_the_interface_by_name():
    assert can.interfaces.BACKENDS["qp_udp"] == ("quadpayload.sim.wire.can_udp", "UdpLoopbackBus")
    base = free_port_range(2)
    with can.Bus(interface="qp_udp", channel=str(base)) as bus:
        assert isinstance(bus, UdpLoopbackBus)
        assert bus.protocol is can.CanProtocol.CAN_FD
        assert "qp_udp" in bus.channel_info


def test_a_dronecan_node_offers_its_bus_descriptor_to_select_on(channel):
    with EscBus("qp_udp", channel, node_id=20) as esc, CanMotorOutput("qp_udp", channel) as out:
        fd = esc.fileno()
        assert isinstance(fd, int) and select.select([fd], [], [], 0.05)[0] == []
        out.send([0.5] * 4)
        assert select.select([fd], [], [], 1.0)[0] == [fd]
        assert len(esc.poll()) == 1
    with EscBus("virtual", f"no-fd-{channel}", node_id=20) as esc:
        assert esc.fileno() is None  # python-can's virtual bus has none: poll it
