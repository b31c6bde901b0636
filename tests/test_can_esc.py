"""The DroneCAN motor path: wire format checked against dronecan, both ends on a virtual bus.

Real frames on python-can's virtual bus (no mocks): the bridge's CanMotorOutput talks to the
vehicle's EscBus; a third, raw bus injects hand-made frames.
"""

from __future__ import annotations

import math
import time
import uuid

import can
import dronecan  # a dependency: a missing one is an error, never a skip
import numpy as np
import pytest
from dronecan.transport import Frame, Transfer
from hypothesis import given, settings
from hypothesis import strategies as st

from quadpayload.bridge.flight.outputs import MotorCommandError, MotorOutput
from quadpayload.bridge.flight.outputs_can import CanMotorOutput
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe, QuadPayloadError, read_params
from quadpayload.sim.vehicle.can_esc import EscBus
from quadpayload.sim.wire.dronecan import (
    ESC_STATUS,
    NODE_STATUS,
    PRIORITY_COMMAND,
    RAW_COMMAND,
    CanBusConfigError,
    DroneCanError,
    EscStatus,
    MotorCommandRefusedError,
    TransferReceiver,
    decode_esc_status,
    decode_raw_command,
    encode_esc_status,
    encode_node_status,
    encode_raw_command,
    message_can_id,
    parse_can_id,
    transfer_frames,
)

CONTROLLER_NODE = 1
ESC_NODE = 20
LSB = 1.0 / 8191


@pytest.fixture
def channel():
    return f"qp-test-{uuid.uuid4().hex}"


@pytest.fixture
def esc(channel):
    bus = EscBus("virtual", channel, node_id=ESC_NODE)
    yield bus
    bus.close()


@pytest.fixture
def out(channel):
    o = CanMotorOutput("virtual", channel, node_id=CONTROLLER_NODE, airframe=Airframe.paper())
    yield o
    o.close()


@pytest.fixture
def raw(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def poll_until(esc: EscBus, n: int, timeout_s: float = 2.0) -> list[np.ndarray]:
    """Poll (bounded in time) until n commands have arrived."""
    got: list[np.ndarray] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got += esc.poll()
    return got


def inject(raw: can.BusABC, frames: list[tuple[int, bytes]]) -> None:
    for can_id, data in frames:
        raw.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True), timeout=0)


def command_frames(cmd: list[int], tid: int = 0, node: int = CONTROLLER_NODE):
    can_id = message_can_id(RAW_COMMAND.dtid, node, PRIORITY_COMMAND)
    return [(can_id, f) for f in transfer_frames(encode_raw_command(cmd), RAW_COMMAND, tid)]


def dronecan_frames(msg, tid: int, node: int, priority: int) -> list[Frame]:
    return Transfer(
        transfer_id=tid, source_node_id=node, payload=msg, transfer_priority=priority
    ).to_frames()


int14 = st.integers(-8192, 8191)


class TestWireFormatMatchesDronecan:
    @pytest.mark.parametrize(
        ("ours", "theirs"),
        [
            (RAW_COMMAND, "uavcan.equipment.esc.RawCommand"),
            (ESC_STATUS, "uavcan.equipment.esc.Status"),
            (NODE_STATUS, "uavcan.protocol.NodeStatus"),
        ],
    )
    def test_data_type_id_signature_and_crc_seed(self, ours, theirs):
        dt = dronecan.TYPENAMES[theirs]
        assert ours.name == theirs
        assert ours.dtid == dt.default_dtid
        assert ours.signature == dt.get_data_type_signature()
        assert ours.crc_seed == dt.base_crc

    def test_four_motor_command_fits_one_frame_eight_need_three(self):
        assert [
            len(f) for f in transfer_frames(encode_raw_command([8191] * 4), RAW_COMMAND, 0)
        ] == [8]
        eight = transfer_frames(encode_raw_command([8191] * 8), RAW_COMMAND, 0)
        assert [len(f) for f in eight] == [8, 8, 3]  # 14 payload + 2 CRC bytes

    @settings(max_examples=300, deadline=None)
    @given(
        cmd=st.lists(int14, min_size=1, max_size=20),
        tid=st.integers(0, 31),
        node=st.integers(1, 127),
        priority=st.integers(0, 31),
    )
    def test_raw_command_frames_are_byte_identical(self, cmd, tid, node, priority):
        theirs = dronecan_frames(
            dronecan.uavcan.equipment.esc.RawCommand(cmd=cmd), tid, node, priority
        )
        ours = transfer_frames(encode_raw_command(cmd), RAW_COMMAND, tid)
        assert [bytes(f.bytes) for f in theirs] == ours
        assert {f.message_id for f in theirs} == {message_can_id(RAW_COMMAND.dtid, node, priority)}

    @settings(max_examples=300, deadline=None)
    @given(cmd=st.lists(int14, min_size=1, max_size=20), tid=st.integers(0, 31))
    def test_dronecan_decodes_our_frames_and_we_decode_theirs(self, cmd, tid):
        can_id = message_can_id(RAW_COMMAND.dtid, 7, PRIORITY_COMMAND)
        ours = transfer_frames(encode_raw_command(cmd), RAW_COMMAND, tid)
        transfer = Transfer()
        transfer.from_frames([Frame(can_id, f) for f in ours])
        assert list(transfer.payload.cmd) == cmd
        assert transfer.transfer_id == tid

        rx = TransferReceiver({RAW_COMMAND.dtid: RAW_COMMAND})
        theirs = dronecan_frames(dronecan.uavcan.equipment.esc.RawCommand(cmd=cmd), tid, 7, 5)
        results = [rx.feed(f.message_id, RAW_COMMAND.dtid, bytes(f.bytes), 0.0) for f in theirs]
        assert results[:-1] == [None] * (len(theirs) - 1)
        assert decode_raw_command(results[-1]) == cmd

    @settings(max_examples=200, deadline=None)
    @given(
        index=st.integers(0, 31),
        rpm=st.integers(-(2**17), 2**17 - 1),
        errors=st.integers(0, 2**32 - 1),
        power=st.integers(0, 127),
        analog=st.one_of(
            st.just((math.nan, math.nan, math.nan)),
            st.tuples(*[st.floats(-60000, 60000, width=16)] * 3),
        ),
        tid=st.integers(0, 31),
    )
    def test_esc_status_is_byte_identical_both_ways(self, index, rpm, errors, power, analog, tid):
        volt, cur, temp = analog
        mine = EscStatus(index, rpm, errors, volt, cur, temp, power)
        msg = dronecan.uavcan.equipment.esc.Status(
            error_count=errors,
            voltage=volt,
            current=cur,
            temperature=temp,
            rpm=rpm,
            power_rating_pct=power,
            esc_index=index,
        )
        theirs = dronecan_frames(msg, tid, ESC_NODE, 16)
        assert [bytes(f.bytes) for f in theirs] == transfer_frames(
            encode_esc_status(mine), ESC_STATUS, tid
        )
        rx = TransferReceiver({ESC_STATUS.dtid: ESC_STATUS})
        payload = [rx.feed(f.message_id, ESC_STATUS.dtid, bytes(f.bytes), 0.0) for f in theirs][-1]
        back = decode_esc_status(payload)
        assert (back.esc_index, back.rpm, back.error_count, back.power_rating_pct) == (
            index,
            rpm,
            errors,
            power,
        )
        for got, want in zip(
            (back.voltage_v, back.current_a, back.temperature_k), analog, strict=True
        ):
            assert got == want or (math.isnan(got) and math.isnan(want))

    @given(uptime=st.integers(0, 2**32 - 1), health=st.integers(0, 3), mode=st.integers(0, 7))
    def test_node_status_is_byte_identical(self, uptime, health, mode):
        msg = dronecan.uavcan.protocol.NodeStatus(
            uptime_sec=uptime, health=health, mode=mode, sub_mode=0, vendor_specific_status_code=0
        )
        theirs = dronecan_frames(msg, 3, ESC_NODE, 20)
        assert [bytes(f.bytes) for f in theirs] == transfer_frames(
            encode_node_status(uptime, health, mode), NODE_STATUS, 3
        )

    def test_bridge_frames_on_the_bus_decode_with_dronecan(self, out, raw):
        u = np.array([0.0, 0.25, 0.7, 1.0])
        out.send(u)
        msg = raw.recv(timeout=1.0)
        assert msg is not None and msg.is_extended_id
        transfer = Transfer()
        transfer.from_frames([Frame(msg.arbitration_id, msg.data)])
        assert transfer.data_type_id == RAW_COMMAND.dtid
        assert transfer.source_node_id == CONTROLLER_NODE
        assert transfer.transfer_priority == PRIORITY_COMMAND
        assert list(transfer.payload.cmd) == [round(x * 8191) for x in u]


class TestCommandsReachTheEscs:
    def test_many_random_commands_arrive_whole_and_in_order(self, out, esc):
        rng = np.random.default_rng(5)
        sent = rng.uniform(0.0, 1.0, size=(3000, 4))
        sent[:8] = [[0, 0, 0, 0], [1, 1, 1, 1], [0, 1, 0, 1], [LSB / 2] * 4, *rng.random((4, 4))]
        got: list[np.ndarray] = []
        i = 0
        while i < len(sent):  # bursts of 1..30 commands between polls
            burst = int(rng.integers(1, 31))
            for u in sent[i : i + burst]:
                assert out.send(u)
            i += burst
            got += poll_until(esc, min(i, len(sent)) - len(got))
        assert len(got) == len(sent)
        got_a = np.array(got)
        np.testing.assert_array_equal(got_a, np.round(sent * 8191) / 8191)
        assert np.max(np.abs(got_a - sent)) <= 0.5 * LSB + 1e-12
        assert esc.errors == 0 and out.tx_errors == 0
        assert esc.commands_received == len(sent)

    def test_a_backlog_is_drained_over_several_polls_in_order(self, esc, raw):
        """poll() stops after its time budget; what is left comes with the next calls."""
        backlog = [[k, k, k, k] for k in range(2000)]
        for k, cmd in enumerate(backlog):
            inject(raw, command_frames(cmd, tid=k))
        first = esc.poll()
        assert 0 < len(first) < len(backlog)
        rest = poll_until(esc, len(backlog) - len(first))
        got = [list((u * 8191).round().astype(int)) for u in first + rest]
        assert got == backlog and esc.errors == 0

    def test_command_of_an_eight_output_controller_is_reassembled(self, esc, raw):
        cmd = [8191, 0, 4096, 100, 1, 2, 3, 4]
        frames = command_frames(cmd, tid=9)
        assert len(frames) == 3
        inject(raw, frames)
        (u,) = poll_until(esc, 1)
        np.testing.assert_array_equal(u, np.array(cmd[:4]) / 8191)
        assert esc.errors == 0

    def test_model_rotor_order_follows_the_ca_rotor_geometry(self, channel, esc):
        """Paper rotors (front, left, rear, right) land on the ESC whose CA_ROTOR sits there."""
        pf = read_params(DEFAULT_PARAMS_PATH)
        # The same airframe with CA_ROTOR0 and CA_ROTOR2 swapped: motor numbering changes.
        p = pf.params
        swapped = p.replace(
            **{f"CA_ROTOR0_{k}": p[f"CA_ROTOR2_{k}"] for k in ("PX", "PY", "PZ", "KM", "CT")},
            **{f"CA_ROTOR2_{k}": p[f"CA_ROTOR0_{k}"] for k in ("PX", "PY", "PZ", "KM", "CT")},
        )
        for params in (p, swapped):
            af = Airframe.from_params(params)

            def motor_at(px_sign: int, py_frd_sign: int, params=params) -> int:
                for n in range(4):
                    px, py = params[f"CA_ROTOR{n}_PX"], params[f"CA_ROTOR{n}_PY"]
                    if np.sign(px) == px_sign and np.sign(py) == py_frd_sign:
                        return n
                raise AssertionError("no rotor there")

            # front (+x), left (-y in FRD), rear (-x), right (+y in FRD)
            expected = [motor_at(1, 0), motor_at(0, -1), motor_at(-1, 0), motor_at(0, 1)]
            with CanMotorOutput("virtual", channel, node_id=2, airframe=af) as o:
                for rotor, motor in enumerate(expected):
                    u_model = np.zeros(4)
                    u_model[rotor] = 1.0
                    o.send_model_order(u_model)
                    (u,) = poll_until(esc, 1)
                    assert list(np.flatnonzero(u)) == [motor]
        assert expected != [2, 1, 3, 0]  # the swap really changed the mapping

    def test_status_reports_rotor_speeds_in_px4_order(self, out, esc):
        assert out.status() is None
        rng = np.random.default_rng(1)
        for omega in rng.uniform(0.0, 1000.0, size=(50, 4)):
            assert esc.publish_status(omega)
            deadline = time.monotonic() + 2.0
            got = None
            while time.monotonic() < deadline:
                got = out.status()
                if got is not None and np.allclose(got, omega, rtol=0, atol=math.pi / 60):
                    break
            # rpm is an integer: at most half an rpm off
            np.testing.assert_allclose(got, omega, rtol=0, atol=math.pi / 60 + 1e-9)
        assert out.errors == 0 and esc.tx_errors == 0
        omega_model = out.status_model_order()
        np.testing.assert_array_equal(omega_model, got[list(out.airframe.model_order)])

    def test_status_is_none_until_every_esc_has_reported(self, channel, out):
        with EscBus("virtual", channel, node_id=21, n_escs=3) as three:
            three.publish_status([1.0, 2.0, 3.0])
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                assert out.status() is None

    def test_each_side_sends_a_node_status_the_other_ignores(self, out, esc, raw):
        out.send([0.5] * 4)
        esc.poll()
        seen = set()
        wanted = {(NODE_STATUS.dtid, CONTROLLER_NODE), (NODE_STATUS.dtid, ESC_NODE)}
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not wanted <= seen:
            msg = raw.recv(timeout=0.05)
            if msg is not None:
                cid = parse_can_id(msg.arbitration_id)
                seen.add((cid.dtid, cid.source_node_id))
        assert wanted <= seen
        out.status()
        assert esc.errors == 0 and out.errors == 0
        assert out.ignored >= 1  # the ESC node's NodeStatus


@pytest.mark.filterwarnings("ignore:The 'bustype' argument:DeprecationWarning")
class TestWithADronecanNode:
    """Both ends interoperate with dronecan's own node on the same virtual bus."""

    @pytest.fixture
    def node(self, channel):
        from dronecan.driver.python_can import PythonCAN

        driver = PythonCAN(channel, bustype="virtual", bitrate=1_000_000)
        # dronecan 1.0.27 flushes after every frame; the virtual bus has no flush_tx_buffer.
        driver._bus.flush_tx_buffer = lambda: None
        n = dronecan.node.Node(driver, node_id=30)
        yield n
        n.close()

    def test_dronecan_node_decodes_commands_and_status(self, node, out, esc):
        esc_types = dronecan.uavcan.equipment.esc
        commands, rpm = [], {}
        node.add_handler(esc_types.RawCommand, lambda e: commands.append(list(e.message.cmd)))
        node.add_handler(
            esc_types.Status, lambda e: rpm.update({e.message.esc_index: e.message.rpm})
        )
        u = [0.1, 0.2, 0.3, 0.4]
        omega = [100.0, 200.0, 300.0, 400.0]
        out.send(u)
        esc.publish_status(omega)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not (commands and len(rpm) == 4):
            node.spin(0)  # zero timeout: dronecan's millisecond timeout bug does not bite
        assert commands == [[round(x * 8191) for x in u]]
        assert [rpm[n] for n in range(4)] == [round(w * 60 / (2 * math.pi)) for w in omega]

    def test_dronecan_node_drives_our_escs(self, node, esc):
        for cmd in ([0, 8191, 4096, 1], [7, 7, 7, 7, 9, 9, 9, 9]):  # one frame, then three
            node.broadcast(dronecan.uavcan.equipment.esc.RawCommand(cmd=cmd), priority=5)
            (u,) = poll_until(esc, 1)
            np.testing.assert_array_equal(u, np.array(cmd[:4]) / 8191)
        assert esc.errors == 0


# ---- malformed input: each case is frames to inject and the reason it must be counted under


def _id(node: int = CONTROLLER_NODE, dtid: int = RAW_COMMAND.dtid) -> int:
    return message_can_id(dtid, node, PRIORITY_COMMAND)


_EIGHT = [100, 200, 300, 400, 500, 600, 700, 800]


def _with_tail(frame: tuple[int, bytes], tail: int) -> tuple[int, bytes]:
    return frame[0], frame[1][:-1] + bytes((tail,))


MALFORMED = {
    "toggle set on a single frame": (
        [_with_tail(command_frames([8191] * 4)[0], 0xE0)],
        "bad_tail",
    ),
    "continuation without a first frame": (
        [_with_tail(command_frames([8191] * 4)[0], 0x40)],
        "bad_tail",
    ),
    "empty frame": ([(_id(), b"")], "bad_tail"),
    "five-byte payload (not a whole number of int14)": (
        [(_id(), bytes(5) + b"\xc0")],
        "wrong_length",
    ),
    "three values for four motors": (command_frames([100, 100, 100]), "refused_value"),
    "short middle frame": (
        (lambda f: [f[0], (f[1][0], f[1][1][:5] + f[1][1][-1:]), f[2]])(command_frames(_EIGHT)),
        "wrong_length",
    ),
    "truncated multi-frame, then a new transfer": (command_frames(_EIGHT)[:2], "truncated"),
    "bad CRC": (
        (lambda f: [(f[0][0], bytes([f[0][1][0] ^ 1]) + f[0][1][1:]), *f[1:]])(
            command_frames(_EIGHT)
        ),
        "bad_crc",
    ),
    "toggle out of sequence": (
        (lambda f: [f[0], _with_tail(f[1], f[1][1][-1] ^ 0x20), f[2]])(command_frames(_EIGHT)),
        "bad_tail",
    ),
    "transfer id changes mid-transfer": (
        (lambda f: [f[0], _with_tail(f[1], f[1][1][-1] ^ 0x01), f[2]])(command_frames(_EIGHT)),
        "bad_tail",
    ),
    "negative value (reverse rotation)": (command_frames([100, -1, 100, 100]), "refused_value"),
}


class TestMalformedFramesAreCountedAndNeverApplied:
    @pytest.mark.parametrize("case", list(MALFORMED))
    def test_case(self, case, esc, raw):
        frames, reason = MALFORMED[case]
        inject(raw, frames)
        sentinel = [1, 2, 3, 4]
        inject(raw, command_frames(sentinel, tid=17))
        got = poll_until(esc, 1)
        assert len(got) == 1, "the malformed transfer must not be applied"
        np.testing.assert_array_equal(got[0], np.array(sentinel) / 8191)
        assert dict(esc.error_counts) == {reason: 1}
        assert esc.errors == 1

    def test_error_frame_is_counted(self, esc, raw):
        raw.send(can.Message(is_error_frame=True, arbitration_id=0, data=b""), timeout=0)
        inject(raw, command_frames([1, 2, 3, 4]))
        assert len(poll_until(esc, 1)) == 1
        assert dict(esc.error_counts) == {"error_frame": 1}

    def test_unfinished_transfer_times_out(self, channel, raw):
        with EscBus("virtual", channel, node_id=ESC_NODE, transfer_timeout_s=0.05) as esc:
            inject(raw, command_frames(_EIGHT)[:2])
            assert esc.poll() == []
            time.sleep(0.1)
            assert esc.poll() == []
            assert dict(esc.error_counts) == {"truncated": 1}

    @pytest.mark.parametrize(
        "can_id",
        [
            _id(dtid=1031),  # RawCommand bytes under RPMCommand's id
            _id(dtid=ESC_STATUS.dtid),
            (PRIORITY_COMMAND << 24)
            | (RAW_COMMAND.dtid & 0xFF) << 16
            | 0x80
            | 1 << 8
            | 1,  # service
            (PRIORITY_COMMAND << 24) | (RAW_COMMAND.dtid & 3) << 8,  # anonymous message
        ],
        ids=["wrong data type id", "esc status", "service frame", "anonymous"],
    )
    def test_frames_of_other_kinds_are_ignored_not_applied(self, can_id, esc, raw):
        data = command_frames([8191] * 4)[0][1]
        inject(raw, [(can_id, data)])
        raw.send(can.Message(arbitration_id=0x406, data=data, is_extended_id=False), timeout=0)
        inject(raw, command_frames([5, 6, 7, 8]))
        got = poll_until(esc, 1)
        assert len(got) == 1 and list(got[0] * 8191) == [5, 6, 7, 8]
        assert esc.ignored == 2 and esc.errors == 0

    def test_commands_from_another_controller_are_refused_when_one_is_set(self, channel, raw):
        with EscBus("virtual", channel, node_id=ESC_NODE, command_node_id=CONTROLLER_NODE) as esc:
            inject(raw, command_frames([8191] * 4, node=CONTROLLER_NODE + 1))
            inject(raw, command_frames([9, 9, 9, 9], node=CONTROLLER_NODE))
            got = poll_until(esc, 1)
            assert len(got) == 1 and list(got[0] * 8191) == [9, 9, 9, 9]
            assert dict(esc.error_counts) == {"foreign_node": 1}

    def test_random_frames_never_crash_and_only_valid_commands_come_out(self, esc, raw):
        rng = np.random.default_rng(11)
        frames = []
        base = list(command_frames(_EIGHT)) + list(command_frames([10, 20, 30, 40]))
        for _ in range(3000):
            can_id, data = base[int(rng.integers(len(base)))]
            data = bytearray(data)
            kind = int(rng.integers(4))
            if kind == 0 and data:
                data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
            elif kind == 1:
                data = data[: int(rng.integers(len(data) + 1))]
            elif kind == 2:
                data = bytearray(rng.integers(0, 256, int(rng.integers(9))).astype(np.uint8))
            frames.append((can_id, bytes(data)))
        got: list[np.ndarray] = []
        for start in range(0, len(frames), 100):
            inject(raw, frames[start : start + 100])
            got += poll_until(esc, 0) + esc.poll()
        for _ in range(200):
            got += esc.poll()
        assert esc.errors > 0
        assert all(u.shape == (4,) and np.all((u >= 0) & (u <= 1)) for u in got)
        inject(raw, command_frames([1, 1, 1, 1], tid=30))
        tail = poll_until(esc, 1)
        assert len(tail) == 1 and list(tail[0] * 8191) == [1, 1, 1, 1]


class TestRefusals:
    @pytest.mark.parametrize(
        "u",
        [
            [math.nan, 0.5, 0.5, 0.5],
            [0.5, math.inf, 0.5, 0.5],
            [0.5, 0.5, -math.inf, 0.5],
            [0.5, 0.5, 0.5, -1e-9],
            [1.0 + 1e-9, 0.5, 0.5, 0.5],
            [0.5, 0.5, 0.5],
            [0.5] * 5,
            ["a", 0.5, 0.5, 0.5],
            None,
            0.5,
            "1111",
            ["0.5"] * 4,
        ],
    )
    def test_bad_vector_raises_and_sends_nothing(self, u, out, esc, raw):
        with pytest.raises(MotorCommandRefusedError) as err:
            out.send(u)
        # what every bridge sink raises, so the runner treats CAN like MAVLink
        assert isinstance(err.value, MotorCommandError)
        assert isinstance(err.value, QuadPayloadError)
        assert raw.recv(timeout=0.05) is None
        assert esc.poll() == [] and out.commands_sent == 0

    def test_boundaries_are_accepted(self, out, esc):
        out.send(np.array([0.0, 1.0, 0.0, 1.0]))
        (u,) = poll_until(esc, 1)
        assert list(u) == [0.0, 1.0, 0.0, 1.0]

    def test_publish_status_refuses_non_finite_speeds(self, esc):
        with pytest.raises(DroneCanError, match="finite"):
            esc.publish_status([1.0, math.nan, 1.0, 1.0])
        with pytest.raises(DroneCanError):
            esc.publish_status([1.0, 1.0, 1.0])


class TestConfiguration:
    @pytest.mark.parametrize("node_id", [0, 128, -1, True, "5", 1.0])
    def test_invalid_node_id(self, node_id, channel):
        with pytest.raises(CanBusConfigError, match="node_id"):
            EscBus("virtual", channel, node_id=node_id)
        with pytest.raises(CanBusConfigError, match="node_id"):
            CanMotorOutput("virtual", channel, node_id=node_id)

    def test_unknown_interface_is_a_clear_error(self):
        with pytest.raises(CanBusConfigError, match="no-such-interface"):
            EscBus("no-such-interface", "x", node_id=ESC_NODE)

    def test_closed_node_refuses_use_and_closes_twice(self, channel):
        esc = EscBus("virtual", channel, node_id=ESC_NODE)
        esc.close()
        esc.close()
        with pytest.raises(DroneCanError, match="closed"):
            esc.poll()

    def test_a_caller_supplied_bus_is_used_and_left_open(self, channel, raw):
        with can.Bus(interface="virtual", channel=channel) as mine:
            with CanMotorOutput(bus=mine, node_id=3, interface="virtual", channel=channel) as o:
                o.send([0.1] * 4)
            msg = raw.recv(timeout=1.0)
            assert parse_can_id(msg.arbitration_id).source_node_id == 3
            mine.send(can.Message(arbitration_id=1, data=b"", is_extended_id=True))  # still open

    def test_the_can_sink_satisfies_the_bridge_output_protocol(self, out):
        assert isinstance(out, MotorOutput)

    def test_model_order_without_airframe_is_a_clear_error(self, channel):
        with CanMotorOutput("virtual", channel, node_id=4) as o:
            with pytest.raises(CanBusConfigError, match="airframe"):
                o.send_model_order([0.5] * 4)

    def test_motor_count_contradicting_the_airframe_is_refused(self, channel):
        with pytest.raises(CanBusConfigError, match="CA_ROTOR_COUNT"):
            CanMotorOutput("virtual", channel, node_id=4, airframe=Airframe.paper(), n_motors=6)

    def test_a_failing_interface_is_counted_not_raised(self, channel):
        bus = can.Bus(interface="virtual", channel=channel)
        with EscBus(bus=bus, interface="virtual", channel=channel, node_id=ESC_NODE) as esc:
            bus.shutdown()  # the interface goes away under the node
            assert esc.poll() == []
            assert esc.rx_errors == 1


class TestWithTheSimulatedVehicle:
    """End to end: the vehicle runtime's ESC bus against the bridge's CAN sink, in OFFBOARD."""

    @staticmethod
    def _keep_sending(out, conn, u, duration_s):
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            out.send(u)
            conn.recv_match(blocking=True, timeout=0.01)  # keep the MAVLink socket drained

    def test_can_commands_fly_the_vehicle_and_its_escs_report_back(self, channel):
        from tests.vehicle_support import qp, running_vehicle

        airframe = Airframe.paper()
        with (
            running_vehicle(can_interface="virtual", can_channel=channel) as (vehicle, conn),
            CanMotorOutput("virtual", channel, node_id=CONTROLLER_NODE, airframe=airframe) as out,
        ):
            deadline = time.monotonic() + 3.0
            omega = None
            while omega is None and time.monotonic() < deadline:
                omega = out.status()
                conn.recv_match(blocking=True, timeout=0.01)
            assert omega is not None, "no esc.Status from the vehicle"
            # spawned in HOLD, hovering: every rotor near the hover speed
            np.testing.assert_allclose(omega, airframe.hover_speed_rad_s, rtol=0.05)

            hover = np.full(4, airframe.hover_speed_rad_s / airframe.omega_max_rad_s)
            self._keep_sending(out, conn, hover, 1.5)  # > 2 Hz for > 1 s, as PX4 wants
            offboard = 6  # PX4 main mode
            flags = qp.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            set_mode = qp.MAV_CMD_DO_SET_MODE
            conn.mav.command_long_send(1, 1, set_mode, 0, flags, offboard, 0, 0, 0, 0, 0)
            ack = None
            deadline = time.monotonic() + 3.0
            while ack is None and time.monotonic() < deadline:
                out.send(hover)
                m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.01)
                if m is not None and m.command == qp.MAV_CMD_DO_SET_MODE:
                    ack = m
            assert ack is not None and ack.result == qp.MAV_RESULT_ACCEPTED

            u = np.array([0.75, 0.70, 0.72, 0.74])  # PX4 motor order
            self._keep_sending(out, conn, u, 0.3)
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                omega = out.status()
                if np.allclose(omega, u * airframe.omega_max_rad_s, atol=1.0):
                    break
                conn.recv_match(blocking=True, timeout=0.01)
            np.testing.assert_allclose(omega, u * airframe.omega_max_rad_s, atol=1.0)
            deadline = time.monotonic() + 1.0  # the vehicle polls at 1 kHz: let it catch up
            while vehicle.can.commands_received < out.commands_sent:
                if time.monotonic() > deadline:
                    break
                time.sleep(0.01)
            assert vehicle.can.commands_received == out.commands_sent  # none lost
            assert vehicle.can.errors == 0 and out.errors == 0
