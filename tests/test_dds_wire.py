"""The DDS wire conventions: px4_msgs layouts, topic names, PX4's thrust curve, stock
parameter sets (pure; no participants)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds")

from quadpayload.bridge.flight.connection import VehicleParams  # noqa: E402
from quadpayload.firmware_params import Airframe, ParamFileError, read_params  # noqa: E402
from quadpayload.firmware_params.px4_dump import parse_param_dump, read_param_dump  # noqa: E402
from quadpayload.sim.vehicle.dds_offboard import ActuatorCommandError, motor_signals  # noqa: E402
from quadpayload.sim.wire import dds as px4  # noqa: E402
from quadpayload.sim.wire.px4_thrust import signal_from_thrust, thrust_from_signal  # noqa: E402
from tests.bridge_harness import ROOT  # noqa: E402
from tests.px4_msg_types import build, msg_type  # noqa: E402

STOCK = ROOT / "tests" / "data" / "px4_stock_quad.params"


def test_topic_names_follow_the_uxrce_dds_client_and_v1_16_versions():
    assert px4.topic_name("vehicle_status", "1.15") == "rt/fmu/out/vehicle_status"
    assert px4.topic_name("vehicle_status", "1.16") == "rt/fmu/out/vehicle_status_v1"
    for name in ("actuator_motors", "vehicle_command", "vehicle_odometry", "offboard_control_mode"):
        assert px4.topic_name(name, "1.16") == px4.topic_name(name, "1.15")
    assert px4.topic_name("actuator_motors") == "rt/fmu/in/actuator_motors"
    got = px4.topic_name("vehicle_odometry", namespace="uav1")
    assert got == "rt/uav1/fmu/out/vehicle_odometry"
    with pytest.raises(ValueError, match="1.15"):
        px4.topic_name("vehicle_status", "1.14")


def test_type_names_are_the_ros2_dds_names():
    for name in px4.TOPICS:
        for release in px4.RELEASES:
            cls = px4.topic_type(name, release)
            msg = cls.__name__.replace("V115", "")
            assert cls.__idl_typename__ == f"px4_msgs::msg::dds_::{msg}_"


@pytest.mark.parametrize(
    "name",
    [
        "OffboardControlMode",
        "ActuatorMotors",
        "VehicleCommand",
        "VehicleCommandAck",
        "VehicleOdometry",
        "VehicleStatus",
    ],
)
def test_the_wire_types_serialize_as_types_built_from_px4s_msg_text(name):
    """Field for field: the same values give the same CDR bytes with both declarations."""
    ours = {"VehicleStatus": px4.VehicleStatusV115}.get(name, getattr(px4, name))
    theirs = msg_type(name)
    rng = np.random.default_rng(7)
    values = {}
    for field in ours.__dataclass_fields__:
        default = getattr(ours(), field)
        if isinstance(default, bool):
            values[field] = bool(rng.integers(2))
        elif isinstance(default, list):
            values[field] = [float(np.float32(v)) for v in rng.normal(size=len(default))]
        elif isinstance(default, float):
            values[field] = float(np.float32(rng.normal()))
        else:
            values[field] = int(rng.integers(0, 100))
    assert ours(**values).serialize() == build(theirs, **values).serialize()


def test_thrust_curve_and_its_inverse():
    s = np.linspace(0.0, 1.0, 21)
    np.testing.assert_allclose(thrust_from_signal(s, 0.0), s)
    np.testing.assert_allclose(thrust_from_signal(s, 1.0), s**2)
    assert thrust_from_signal(np.array([0.5]), 0.5)[0] == pytest.approx(0.375)
    for f in (0.0, 1e-9, 0.3, 0.7, 1.0):
        np.testing.assert_allclose(signal_from_thrust(thrust_from_signal(s, f), f), s, atol=1e-9)
    with pytest.raises(ValueError, match="THR_MDL_FAC"):
        thrust_from_signal(s, 1.5)


def test_thrust_and_torque_setpoints_round_trip_through_px4s_mixing():
    from quadpayload.sim.wire.px4_mixing import (
        effectiveness,
        normalized_mix,
        setpoints_from_thrusts,
        thrusts_from_setpoints,
    )

    af = Airframe.paper()
    mix, scale = normalized_mix(effectiveness(af))
    rng = np.random.default_rng(3)
    for t in rng.uniform(0.2, 0.6, size=(20, 4)):
        torque, thrust = setpoints_from_thrusts(t, af)
        assert thrust[0] == thrust[1] == 0.0 and thrust[2] < 0  # upward is -z (FRD)
        np.testing.assert_allclose(thrusts_from_setpoints(torque, thrust, mix), t, atol=1e-12)
    # PX4's normalization for a '+' quad: full collective thrust is -1, a unit roll torque
    # moves the two side rotors by one unit each.
    torque, thrust = setpoints_from_thrusts(np.ones(4), af)
    assert thrust[2] == pytest.approx(-1.0) and np.allclose(torque, 0.0)
    np.testing.assert_allclose(sorted(np.abs(mix[:, 0])), [0, 0, 1, 1], atol=1e-12)


def test_actuator_motors_values_as_px4_reads_them():
    # NaN stops a motor, negative thrust on a non-reversible motor too; the rest is the curve.
    got = motor_signals([0.25, math.nan, -0.5, 1.0] + [math.nan] * 8, 4, 1.0)
    np.testing.assert_allclose(got, [0.5, 0.0, 0.0, 1.0])
    for bad in ([1.5, 0, 0, 0], [math.inf, 0, 0, 0], [0, 0, -1.01, 0]):
        with pytest.raises(ActuatorCommandError):
            motor_signals(bad, 4, 0.0)


def test_the_stock_px4_dump_reads_whole_and_has_no_qp_parameters():
    dump = read_param_dump(STOCK)
    names = [e.name for e in dump]
    assert len(names) == len(set(names)) > 150
    assert not [n for n in names if n.startswith("QP_")]
    assert {e.name: e.value for e in dump}["COM_OBL_RC_ACT"] == 0  # PX4's default: Position
    with pytest.raises(ParamFileError, match=":2: B"):
        parse_param_dump("1\t1\tA\t1\t6\n1\t1\tB\tx\t6\n")
    with pytest.raises(ParamFileError, match="duplicate"):
        parse_param_dump("1\t1\tA\t1\t6\n1\t1\tA\t2\t6\n")


def _served(dump):
    return VehicleParams({e.name: (e.value, int(e.ptype)) for e in dump})


def test_a_stock_parameter_set_needs_the_local_airframe_and_merges_over_it():
    served = _served(read_param_dump(STOCK))
    with pytest.raises(ParamFileError, match="--airframe FILE"):
        served.airframe()
    local = read_params(ROOT / "firmware_params" / "quad_plus_paper.params").params
    merged = VehicleParams(served.values, local=local)
    assert merged.airframe().params_hash() == Airframe.paper().params_hash()
    ps = merged.paramset()
    assert ps["COM_OBL_RC_ACT"] == 0 and ps["THR_MDL_FAC"] == 1.0  # the vehicle's win
    assert ps["QP_MASS_PAY"] == local["QP_MASS_PAY"]  # the file gives what is not served


def test_only_the_parameters_the_bridge_uses_are_validated():
    dump = read_param_dump(STOCK)
    local = read_params(ROOT / "firmware_params" / "quad_plus_paper.params").params
    values = {e.name: (e.value, int(e.ptype)) for e in dump}
    values["COM_DISARM_LAND"] = (-5.0, 9)  # outside the schema's range, but not used here
    VehicleParams(values, local=local).airframe()
    values["CA_ROTOR0_CT"] = (-3.0, 9)  # used: refused, naming it
    with pytest.raises(ParamFileError, match="CA_ROTOR0_CT"):
        VehicleParams(values, local=local).airframe()
