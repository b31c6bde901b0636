"""The parameter protocol's edge cases over real MAVLink (loopback UDP, a vehicle in a thread):
what PX4 does with them, and that a refusal never changes a value."""

from __future__ import annotations

import struct
import time

import pytest

from quadpayload.sim.wire.dialect import mavlink as qp
from tests.vehicle_support import recv, running_vehicle


@pytest.fixture(scope="module")
def vehicle():
    with running_vehicle() as pair:
        yield pair


def _value(conn, name: str):
    return recv(conn, "PARAM_VALUE", 5.0, lambda m: m.param_id == name)


def _refusal(conn, fragment: str) -> str | None:
    """The next 'Param refused' STATUSTEXT holding ``fragment`` (chunks of one id joined)."""
    deadline = time.monotonic() + 5.0
    texts: dict[int, str] = {}
    while time.monotonic() < deadline:
        m = recv(conn, "STATUSTEXT", max(deadline - time.monotonic(), 0.01))
        if m is None:
            return None
        key = m.id if m.id else -id(m)
        texts[key] = texts.get(key, "") + m.text
        if texts[key].startswith("Param refused") and fragment in texts[key]:
            return texts[key]
    return None


def test_a_fractional_real32_for_an_int32_parameter_is_refused_unchanged(vehicle):
    v, conn = vehicle
    before = v.params.params["COM_OBL_RC_ACT"]
    # REAL32 as the type: the value is read as a float, 4.5 is no integer
    conn.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", 4.5, qp.MAV_PARAM_TYPE_REAL32)
    reply = _value(conn, "COM_OBL_RC_ACT")
    assert reply is not None and reply.param_type == qp.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", reply.param_value))[0] == before
    assert _refusal(conn, "not an integer") is not None
    assert v.params.params["COM_OBL_RC_ACT"] == before


@pytest.mark.parametrize("ptype", [qp.MAV_PARAM_TYPE_UINT8, qp.MAV_PARAM_TYPE_REAL64])
def test_a_param_type_other_than_int32_or_real32_is_refused(vehicle, ptype):
    v, conn = vehicle
    before = v.params.params["QP_MASS_PAY"]
    conn.mav.param_set_send(1, 1, b"QP_MASS_PAY", 0.07, ptype)
    reply = _value(conn, "QP_MASS_PAY")
    assert reply is not None and reply.param_value == pytest.approx(before)
    assert _refusal(conn, f"param_type {ptype}") is not None
    assert v.params.params["QP_MASS_PAY"] == before


def test_reading_an_index_out_of_range_gets_no_answer_and_in_range_gets_its_parameter(vehicle):
    v, conn = vehicle
    count = v.params.count
    conn.mav.param_request_read_send(1, 1, b"", count)  # one past the last
    conn.mav.param_request_read_send(1, 1, b"", count - 1)  # the last: answered
    reply = recv(conn, "PARAM_VALUE", 5.0)
    assert reply is not None and reply.param_index == count - 1 and reply.param_count == count
    assert reply.param_id == v.params.names[count - 1]


def test_a_16_character_name_without_nul_is_read_whole(vehicle):
    v, conn = vehicle
    long_names = [n for n in v.params.names if len(n) == 16]
    if not long_names:  # the schema has none at 16 characters: one that is not a parameter
        conn.mav.param_request_read_send(1, 1, b"QP_SIXTEEN_CHARS", -1)
        conn.mav.param_request_read_send(1, 1, b"QP_MASS_PAY", -1)
        reply = recv(conn, "PARAM_VALUE", 5.0)
        assert reply is not None and reply.param_id == "QP_MASS_PAY"  # the first: no answer
    else:
        name = long_names[0]
        conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        reply = _value(conn, name)
        assert reply is not None and reply.param_id == name


def test_an_unknown_name_is_refused_and_read_gets_no_answer(vehicle):
    _, conn = vehicle
    conn.mav.param_set_send(1, 1, b"QP_NO_SUCH", 1.0, qp.MAV_PARAM_TYPE_REAL32)
    assert _refusal(conn, "does not exist") is not None
    conn.mav.param_request_read_send(1, 1, b"QP_NO_SUCH", -1)
    conn.mav.param_request_read_send(1, 1, b"QP_MASS_PAY", -1)
    reply = recv(conn, "PARAM_VALUE", 5.0)
    assert reply is not None and reply.param_id == "QP_MASS_PAY"


def test_an_int32_whose_bytes_form_a_signalling_nan_goes_both_ways_exactly(vehicle):
    """SIH_LOC_LAT0 = -6000000 (0.6 deg south): its bytes 0xFFA47280 are a signalling NaN as
    a float32; a Python float would set the quiet bit (-6000000 -> -1805696)."""
    v, conn = vehicle
    lat = -6_000_000
    raw = struct.pack("<i", lat)
    assert struct.unpack("<I", raw)[0] & 0x7FC00000 == 0x7F800000  # sNaN pattern
    # PARAM_SET with the exact bytes (pymavlink packs a float, so the packet is built here)
    enc = qp.MAVLink(None, 255, 190)
    msg = qp.MAVLink_param_set_message(1, 1, b"SIH_LOC_LAT0", 0.0, qp.MAV_PARAM_TYPE_INT32)
    payload = bytearray(msg.unpacker.pack(0.0, 1, 1, msg._param_id_raw, msg.param_type))
    payload[0:4] = raw
    conn.write(msg._pack(enc, msg.crc_extra, bytes(payload)))
    reply = _value(conn, "SIH_LOC_LAT0")
    assert reply is not None
    assert v.params.params["SIH_LOC_LAT0"] == lat
    # the PARAM_VALUE carries the same bytes (read from the packet: pymavlink's float cannot)
    from quadpayload.bridge.flight.connection import decode_param_value

    assert decode_param_value(reply) == lat
    conn.mav.param_request_read_send(1, 1, b"SIH_LOC_LAT0", -1)
    again = _value(conn, "SIH_LOC_LAT0")
    assert again is not None and decode_param_value(again) == lat
