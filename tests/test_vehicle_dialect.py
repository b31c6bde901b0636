"""The project dialect: shipped module = mavgen's output; its message ids free in common."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest

from quadpayload.sim.wire.dialect import generate
from quadpayload.sim.wire.dialect import mavlink as qp


def test_shipped_module_is_what_mavgen_produces(tmp_path):
    out = generate.generate(tmp_path / "quadpayload.py")
    assert out.read_bytes() == generate.MODULE_PATH.read_bytes(), (
        "sim/wire/dialect/quadpayload.py is stale: "
        "run `python -m quadpayload.sim.wire.dialect.generate`"
    )


@pytest.mark.parametrize("name", ["PAYLOAD_STATE", "CABLE_SENSOR"])
def test_the_dialects_message_ids_are_unused_by_common_xml(name):
    common = ET.parse(generate.pymavlink_definitions_dir() / "common.xml")
    std = ET.parse(generate.pymavlink_definitions_dir() / "standard.xml")
    minimal = ET.parse(generate.pymavlink_definitions_dir() / "minimal.xml")
    ids = {int(m.get("id")) for t in (common, std, minimal) for m in t.iter("message")}
    ours = ET.parse(generate.XML_PATH)
    (msg,) = [m for m in ours.iter("message") if m.get("name") == name]
    assert int(msg.get("id")) not in ids
    assert getattr(qp, f"MAVLINK_MSG_ID_{name}") == int(msg.get("id"))


def test_payload_state_round_trips_through_pymavlink():
    sender = qp.MAVLink(None, 1, 1)
    receiver = qp.MAVLink(None, 255, 190)
    m = qp.MAVLink_payload_state_message(
        123456789, 1.0, -2.0, -3.0, 0.1, 0.2, 0.3, math.pi / 2, 0.01, 0.5, -0.5, 0.49, 1
    )
    (back,) = receiver.parse_buffer(m.pack(sender))
    assert back.get_type() == "PAYLOAD_STATE"
    assert back.time_usec == 123456789
    assert (back.x, back.y, back.z, back.alpha, back.tension, back.taut) == pytest.approx(
        (1.0, -2.0, -3.0, math.pi / 2, 0.49, 1), rel=1e-6
    )


def test_cable_sensor_round_trips_through_pymavlink_from_a_peripheral_component():
    sender = qp.MAVLink(None, 1, qp.MAV_COMP_ID_PERIPHERAL)
    receiver = qp.MAVLink(None, 255, 190)
    m = qp.MAVLink_cable_sensor_message(987654321, 0.0123, -0.0456, 8, -30, 4096, 0, 1)
    (back,) = receiver.parse_buffer(m.pack(sender))
    assert back.get_type() == "CABLE_SENSOR"
    assert back.get_srcComponent() == 158
    assert (back.time_usec, back.count_x, back.count_y, back.counts_per_rev) == (
        987654321, 8, -30, 4096,
    )  # fmt: skip
    assert (back.angle_x, back.angle_y) == pytest.approx((0.0123, -0.0456), rel=1e-6)


def test_common_messages_are_the_installed_pymavlinks():
    from pymavlink.dialects.v20 import common

    for name in ("HEARTBEAT", "ATTITUDE", "SET_ACTUATOR_CONTROL_TARGET", "ODOMETRY"):
        ours = getattr(qp, f"MAVLink_{name.lower()}_message")
        theirs = getattr(common, f"MAVLink_{name.lower()}_message")
        assert ours.crc_extra == theirs.crc_extra
