"""The bridge's link: heartbeat timeout, parameters (byte-wise, re-requests), TIMESYNC."""

from __future__ import annotations

import struct
import threading
import time

import pytest

from quadpayload.bridge.flight import connection as link
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe, read_params
from quadpayload.sim.wire.dialect import quadpayload as mav
from tests.bridge_harness import free_udp_port, vehicle


def _param_value_msg(value, ptype, name=b"X", count=1, index=0):
    wire = link.encode_param_value(value, ptype)
    sender = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = mav.MAVLink_param_value_message(name, wire, ptype, count, index).pack(sender)
    return mav.MAVLink(None).parse_buffer(buf)[0]


class TestParamDecoding:
    @pytest.mark.parametrize("value", [0, 1, -1, 473977420, -2147483648, 2147483647,
                                       2143289345, -4194304])  # fmt: skip
    def test_int32_comes_back_exactly_even_when_its_bytes_are_a_nan(self, value):
        # -1 = 0xFFFFFFFF, 2143289345 = 0x7FC00001 and -4194304 = 0xFFC00000 are NaNs as
        # floats; the decoder reads the packet's bytes, not the float
        assert link.decode_param_value(_param_value_msg(value, 6)) == value

    def test_real32_is_the_float(self):
        assert link.decode_param_value(_param_value_msg(0.05, 9)) == pytest.approx(0.05)

    def test_unsupported_type_is_a_clear_error(self):
        with pytest.raises(link.LinkError, match="MAV_PARAM_TYPE 8"):
            link.decode_param_value(_param_value_msg(1.0, 8))


def test_no_heartbeat_is_a_clear_error_after_the_timeout():
    conn = link.open_link(f"udpin:127.0.0.1:{free_udp_port()}")
    try:
        t0 = time.monotonic()
        with pytest.raises(link.LinkError, match="no vehicle heartbeat within 0.5 s"):
            link.wait_heartbeat(conn, timeout_s=0.5)
        # it waited the whole timeout (a lower bound: load only lengthens the wait)
        assert time.monotonic() - t0 >= 0.5
    finally:
        conn.close()


def test_parameters_and_timesync_from_the_simulated_vehicle(tmp_path):
    port = free_udp_port()
    with vehicle([port], log_path=tmp_path / "sim.log"):
        conn = link.open_link(f"udpin:127.0.0.1:{port}")
        try:
            hb = link.wait_heartbeat(conn, timeout_s=30)
            assert (conn.target_system, conn.target_component) == (1, 1)
            assert link.mode_name(hb) == "hold"
            params = link.fetch_params(conn)
            ts = link.estimate_timesync(conn, n=5)
        finally:
            conn.close()
    shipped = read_params(DEFAULT_PARAMS_PATH).params
    got = params.paramset()
    assert dict(got) == dict(shipped)
    assert params.values["SIH_LOC_LAT0"] == (473977420, 6)
    assert params.airframe().params_hash() == Airframe.paper().params_hash()
    assert ts.samples == 5 and 0 < ts.rtt_s <= ts.rtt_median_s < 0.5


class _LossyParamServer:
    """A parameter server on a lossy link: the first PARAM_REQUEST_LIST answer skips some
    indices (as UDP loss would); PARAM_REQUEST_READ by index is answered."""

    def __init__(self, port, params, drop):
        self.conn = link.open_link(f"udpout:127.0.0.1:{port}", source_system=1,
                                   source_component=1)  # fmt: skip
        self.items = list(params.items())
        self.drop = set(drop)
        self.reads = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _send(self, i):
        name, (value, ptype) = self.items[i]
        self.conn.mav.param_value_send(name.encode(), link.encode_param_value(value, ptype),
                                       ptype, len(self.items), i)  # fmt: skip

    def _run(self):
        deadline = time.monotonic() + 30
        while not self.stop.is_set() and time.monotonic() < deadline:
            self.conn.mav.heartbeat_send(2, 12, 1, 0, 3)
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            if msg.get_type() == "PARAM_REQUEST_LIST":
                for i in range(len(self.items)):
                    if i not in self.drop:
                        self._send(i)
            elif msg.get_type() == "PARAM_REQUEST_READ":
                self.reads.append(msg.param_index)
                self._send(msg.param_index)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.conn.close()


def test_missing_indices_are_requested_again():
    shipped = read_params(DEFAULT_PARAMS_PATH).params
    values = {n: (v, int(shipped.type_of(n))) for n, v in shipped.items()}
    port = free_udp_port()
    conn = link.open_link(f"udpin:127.0.0.1:{port}")
    server = _LossyParamServer(port, values, drop={3, 7, 20})
    try:
        link.wait_heartbeat(conn, timeout_s=10)
        got = link.fetch_params(conn, timeout_s=10, retry_after_s=0.3)
    finally:
        server.close()
        conn.close()
    assert sorted(server.reads) == [3, 7, 20]
    assert got.values == values
    assert struct.pack("<i", got.values["SIH_LOC_LON0"][0]) == struct.pack("<i", 85455940)


class _DeafCommandTaker:
    """A vehicle end on a link that loses the first ``lost`` COMMAND_LONGs of ``command``
    (or their acks): it answers from the next one on, and keeps each one's confirmation."""

    def __init__(self, port, lost, command=mav.MAV_CMD_SET_MESSAGE_INTERVAL):
        self.conn = link.open_link(f"udpout:127.0.0.1:{port}", source_system=1,
                                   source_component=1)  # fmt: skip
        self.lost, self.seen, self.command, self.confirmations = lost, 0, command, []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        deadline = time.monotonic() + 30
        while not self.stop.is_set() and time.monotonic() < deadline:
            self.conn.mav.heartbeat_send(2, 12, 1, 0, 3)
            msg = self.conn.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
            if msg is None or msg.command != self.command:
                continue
            self.seen += 1
            self.confirmations.append(msg.confirmation)
            if self.seen > self.lost:
                self.conn.mav.command_ack_send(msg.command, mav.MAV_RESULT_ACCEPTED)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.conn.close()


def test_a_stream_request_survives_nine_lost_round_trips():
    # 50 % loss each way: a round trip succeeds one time in four; eight tries were too few.
    port = free_udp_port()
    conn = link.open_link(f"udpin:127.0.0.1:{port}")
    taker = _DeafCommandTaker(port, lost=9)
    try:
        link.wait_heartbeat(conn, timeout_s=10)
        assert link.set_message_interval(conn, mav.MAVLINK_MSG_ID_ATTITUDE, 250.0)
    finally:
        taker.close()
        conn.close()
    assert taker.seen == 10


@pytest.mark.parametrize(
    "command, start",
    [
        (mav.MAV_CMD_DO_SET_MODE, lambda conn: link.set_mode(conn, "offboard")),
        (mav.MAV_CMD_COMPONENT_ARM_DISARM, lambda conn: link.arm(conn)),
    ],
    ids=["offboard", "arm"],
)
def test_start_up_commands_survive_nine_lost_round_trips(command, start):
    # Setting a mode or arming twice changes nothing, so they are retried as long as the
    # stream requests: 16 tries, each resend with the next MAVLink confirmation number.
    port = free_udp_port()
    conn = link.open_link(f"udpin:127.0.0.1:{port}")
    taker = _DeafCommandTaker(port, lost=9, command=command)
    try:
        link.wait_heartbeat(conn, timeout_s=10)
        start(conn)  # raises unless accepted
    finally:
        taker.close()
        conn.close()
    assert taker.seen == 10
    assert taker.confirmations == list(range(10))
