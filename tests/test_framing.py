"""The vehicle's own MAVLink 2 framing gives pymavlink's bytes, and falls back where it must."""

from __future__ import annotations

import math

import pytest

from quadpayload.sim.vehicle import framing
from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from quadpayload.sim.vehicle.sensors.cable_encoder import CABLE_SENSOR_COMPONENT
from quadpayload.sim.vehicle.services.params import param_value_message
from quadpayload.sim.vehicle.services.statustext import statustext_messages
from quadpayload.sim.wire.dialect import mavlink as mav
from quadpayload.sim.wire.signing import SigningMAVLink
from tests.vehicle_support import HOVER, free_udp_port


@pytest.fixture(scope="module")
def messages():
    """Every stream the vehicle builds, from a nominal and an ideal snapshot, and a reading of
    the cable encoder (after a few steps, so the estimate and the ESC reading exist)."""
    out = []
    for realism in ("nominal", "ideal"):
        rt = VehicleRuntime(
            VehicleConfig(links=(f"udpout:127.0.0.1:{free_udp_port()}",), lockstep=True,
                          spawn=HOVER, realism=realism, truth=True)
        )  # fmt: skip
        try:
            readings = []
            for _ in range(20):
                rt._advance(4)
                rt._emit_telemetry()
                readings += rt.sensing.suite.cable_readings(rt.now_s + 1.0)
            snap = rt.snapshot()
            for name, build in tm.BUILDERS.items():
                msg = build(snap)
                assert msg is not None, f"{name} not built at {realism}"
                out.append(msg)
            out += [tm.cable_sensor(r) for r in readings[:2]]
        finally:
            rt.close()
    return out


def _encoder(sys_id: int = 1, comp_id: int = 1, seq: int = 0):
    enc = SigningMAVLink(None, sys_id, comp_id)
    enc.seq = seq
    return enc


@pytest.mark.parametrize("seq", [0, 1, 200, 255])
def test_frames_are_pymavlinks_bytes_for_every_stream(messages, seq):
    for comp in (1, CABLE_SENSOR_COMPONENT):
        for msg in messages:
            ours = framing.frame(msg, _encoder(7, comp, seq))
            theirs = type(msg).pack(msg, _encoder(7, comp, seq))
            assert ours == theirs, msg.get_type()


def test_frames_decode_to_the_same_fields(messages):
    parser = mav.MAVLink(None, 255, 190)
    for msg in messages:
        got = parser.parse_char(framing.frame(msg, _encoder(seq=3)))
        assert got is not None and got.get_type() == msg.get_type()
        for name in msg.get_fieldnames():
            a, b = getattr(got, name), getattr(msg, name)
            if isinstance(b, float) and math.isnan(b):
                assert math.isnan(a)
            elif isinstance(b, float):
                assert a == pytest.approx(b, rel=1e-6, abs=1e-6), name
            elif isinstance(b, list):
                assert len(a) == len(b), name
        assert got.get_seq() == 3


def test_the_payload_is_packed_once_per_message(messages):
    msg = next(m for m in messages if m.get_type() == "ODOMETRY")
    first = framing.payload(msg)
    msg.x = 123.0  # messages are not changed after they are built; the packed bytes stand
    assert framing.payload(msg) is first


def test_an_all_zero_payload_keeps_one_byte():
    msg = mav.MAVLink_system_time_message(0, 0)
    frame = framing.frame(msg, _encoder())
    assert frame == mav.MAVLink_system_time_message(0, 0).pack(_encoder())
    assert frame[1] == 1  # payload length


def test_signed_packets_and_character_fields_go_through_pymavlink():
    signed = _encoder(seq=9)
    st = mav.MAVLinkSigning()
    st.secret_key = bytes(range(32))
    st.sign_outgoing = True
    st.link_id = 2
    st.timestamp = 1000
    signed.signing = st
    msg = mav.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    frame = framing.frame(msg, signed)
    assert frame[2] & mav.MAVLINK_IFLAG_SIGNED and len(frame) == 12 + 28 + 13
    assert st.timestamp == 1001  # pymavlink signed it
    text = statustext_messages(mav.MAV_SEVERITY_INFO, "hello", 1)[0]
    assert framing.payload(text) is None
    assert framing.frame(text, _encoder()) == text.pack(_encoder())

    class Reply:  # PARAM_VALUE carrying a float32's exact bytes: its own pack
        name, wire_value, ptype, count, index = "QP_X", 0.0, 6, 1, 0
        wire_bytes = b"\x01\x00\xa0\x7f"

    exact = param_value_message(Reply())
    assert framing.payload(exact) is None
    assert framing.frame(exact, _encoder())[10:14] == Reply.wire_bytes
