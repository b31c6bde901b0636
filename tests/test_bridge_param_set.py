"""The bridge's PARAM_SET (``connection.send_param_set``): every INT32 goes to the vehicle and
comes back exactly, also one whose bytes form a float32 signalling NaN (a Python float on the
way would set the NaN's quiet bit and change the integer)."""

from __future__ import annotations

import struct

import pytest

from quadpayload.bridge.flight.connection import (
    decode_param_value,
    encode_param_value,
    param_set_message,
    send_param_set,
)
from quadpayload.sim.wire.dialect import quadpayload as mav
from tests.vehicle_support import recv, running_vehicle


def _is_signalling_nan(value: int) -> bool:
    bits = struct.unpack("<I", struct.pack("<i", value))[0]
    return bits & 0x7FC00000 == 0x7F800000 and bits & 0x003FFFFF != 0


def _value_field(msg) -> bytes:
    """The four bytes of the value field as they came over the wire (MAVLink 2: after the
    10-byte header)."""
    buf = msg.get_msgbuf()
    assert buf[0] == 0xFD
    return bytes(buf[10:14])


@pytest.mark.parametrize("value", [-6_000_000, 2139095041, -8_388_607, 0x7FBFFFFF])
def test_the_packet_carries_the_int32_s_own_bytes(value):
    assert _is_signalling_nan(value)
    sender = mav.MAVLink(None, srcSystem=255, srcComponent=191)
    buf = param_set_message(sender, 1, 1, "SIH_LOC_LAT0", value, 6).pack(sender)
    got = mav.MAVLink(None).parse_buffer(buf)[0]  # the receiver's parser: the CRC holds
    assert got.get_type() == "PARAM_SET" and got.param_id == "SIH_LOC_LAT0"
    assert _value_field(got) == struct.pack("<i", value)
    # while a float on the way would have changed it (the bug this function avoids)
    as_float = encode_param_value(value, 6)
    via_float = mav.MAVLink_param_set_message(1, 1, b"SIH_LOC_LAT0", as_float, 6).pack(sender)
    assert _value_field(mav.MAVLink(None).parse_buffer(via_float)[0]) != struct.pack("<i", value)


def test_a_real32_is_the_float():
    sender = mav.MAVLink(None, srcSystem=255, srcComponent=191)
    buf = param_set_message(sender, 1, 1, "QP_MASS_PAY", 0.0625, 9).pack(sender)
    got = mav.MAVLink(None).parse_buffer(buf)[0]
    assert got.param_value == 0.0625 and got.param_type == 9


def test_a_signalling_nan_int32_goes_bridge_vehicle_bridge_exactly():
    """SIH_LOC_LAT0 = -6000000 (0.6 deg south) is 0xFFA47280: a float32 signalling NaN."""
    lat = -6_000_000
    assert _is_signalling_nan(lat)
    with running_vehicle() as (v, conn):
        conn.target_system, conn.target_component = 1, 1
        send_param_set(conn, "SIH_LOC_LAT0", lat, 6)
        echo = recv(conn, "PARAM_VALUE", 5.0, lambda m: m.param_id == "SIH_LOC_LAT0")
        assert echo is not None
        assert v.params.params["SIH_LOC_LAT0"] == lat  # the vehicle stored the integer
        assert decode_param_value(echo) == lat  # and the bridge reads it back
        conn.mav.param_request_read_send(1, 1, b"SIH_LOC_LAT0", -1)
        again = recv(conn, "PARAM_VALUE", 5.0, lambda m: m.param_id == "SIH_LOC_LAT0")
        assert again is not None and decode_param_value(again) == lat
