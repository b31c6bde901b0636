"""Takeoff and landing as PX4 SITL does them: spawn landed and disarmed, arm, take off, hold,
land beside the payload, disarm by itself. Over loopback with a pymavlink client, real time.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from quadpayload.sim.plant.state import PSI
from quadpayload.sim.vehicle.flight_controller import Spawn
from quadpayload.sim.vehicle.runtime import VehicleConfig
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.vehicle_support import (
    command,
    drain,
    recv,
    running_vehicle,
    send_motor,
    set_mode,
    stream_for_vehicle_time,
)

#: Exact kinematics are checked below (the quad on its gear to 1 cm, from LOCAL_POSITION_NED):
#: the ideal vehicle, with the truth (PAYLOAD_STATE).
LANDED = VehicleConfig(
    spawn=Spawn(kind="landed", payload_offset_m=(0.1, 0.0)), realism="ideal", truth=True
)
CABLE_M = 0.5
#: docs/ground.md: a climb of at most 0.5 m/s lifts the payload with a swing below
#: asin(offset / Lr) + 0.5 deg.
SWING_BOUND_RAD = math.asin(0.1 / CABLE_M) + math.radians(0.5)
TAKEOFF_CUSTOM_MODE = (4 << 16) | (2 << 24)
HOLD_CUSTOM_MODE = (4 << 16) | (3 << 24)
ORIGIN_ALT_M = 489.4  # SIH_LOC_H0 of the shipped airframe


def _swing_rad(pay) -> float:
    """Cable angle from the upward vertical, from PAYLOAD_STATE's alpha, beta."""
    return math.acos(max(-1.0, min(1.0, math.sin(pay.alpha) * math.cos(pay.beta))))


def test_spawns_landed_and_disarmed_with_the_payload_on_the_ground():
    with running_vehicle(LANDED) as (_, conn):
        hb = recv(conn, "HEARTBEAT", 2.0)
        assert not hb.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED
        ess = recv(conn, "EXTENDED_SYS_STATE", 2.0)
        assert ess.landed_state == qp.MAV_LANDED_STATE_ON_GROUND
        pay = recv(conn, "PAYLOAD_STATE", 2.0)
        assert pay.z == pytest.approx(0.0, abs=1e-6)
        pos = recv(conn, "GLOBAL_POSITION_INT", 2.0)
        assert pos.relative_alt == pytest.approx(80, abs=2)  # gear height 0.08 m, in mm


def test_arm_takeoff_hold_land_and_disarm_by_itself():
    with running_vehicle(LANDED) as (_, conn):
        assert command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == qp.MAV_RESULT_ACCEPTED
        ack = command(conn, qp.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), ORIGIN_ALT_M + 2.0)
        assert ack.result == qp.MAV_RESULT_ACCEPTED
        states = []
        lift_off_s = None
        peak_swing = 0.0
        hold_seen = None
        deadline = time.monotonic() + 60.0  # bounds a broken run (20 s of vehicle time)
        while time.monotonic() < deadline:
            m = conn.recv_match(
                type=["PAYLOAD_STATE", "EXTENDED_SYS_STATE", "HEARTBEAT"],
                blocking=True,
                timeout=0.2,
            )
            if m is None:
                continue
            t = m.get_type()
            if t == "EXTENDED_SYS_STATE" and (not states or states[-1] != m.landed_state):
                states.append(m.landed_state)
            elif t == "PAYLOAD_STATE":
                if lift_off_s is None and -m.z > 0.01:
                    lift_off_s = m.time_usec * 1e-6
                if lift_off_s is not None and m.time_usec * 1e-6 - lift_off_s <= 3.0:
                    peak_swing = max(peak_swing, _swing_rad(m))
            elif t == "HEARTBEAT" and m.custom_mode == HOLD_CUSTOM_MODE:
                hold_seen = time.monotonic()
                break
        assert hold_seen is not None, "takeoff did not end in Hold"
        assert lift_off_s is not None, "the payload never left the ground"
        assert peak_swing < SWING_BOUND_RAD
        pos = recv(conn, "GLOBAL_POSITION_INT", 2.0)
        assert pos.relative_alt == pytest.approx(2000, abs=150)
        # Hold 10 s: stays at 2 m, payload hanging.
        end = hold_seen + 10.0
        while time.monotonic() < end:
            pos = recv(conn, "GLOBAL_POSITION_INT", 1.0)
            assert pos.relative_alt == pytest.approx(2000, abs=150)
            ess = recv(conn, "EXTENDED_SYS_STATE", 1.0)
            if states[-1] != ess.landed_state:
                states.append(ess.landed_state)
        pay = recv(conn, "PAYLOAD_STATE", 1.0)
        assert -pay.z == pytest.approx(1.5, abs=0.15)
        assert command(conn, qp.MAV_CMD_NAV_LAND).result == qp.MAV_RESULT_ACCEPTED
        disarmed = None
        deadline = time.monotonic() + 60.0  # bounds a broken run (20 s of vehicle time)
        while time.monotonic() < deadline:
            m = conn.recv_match(
                type=["EXTENDED_SYS_STATE", "STATUSTEXT"], blocking=True, timeout=0.2
            )
            if m is None:
                continue
            if m.get_type() == "EXTENDED_SYS_STATE" and states[-1] != m.landed_state:
                states.append(m.landed_state)
            elif m.get_type() == "STATUSTEXT" and "Disarmed by landing" in m.text:
                disarmed = m
                break
        assert disarmed is not None, "no automatic disarm after the land command"
        assert states == [
            qp.MAV_LANDED_STATE_TAKEOFF,
            qp.MAV_LANDED_STATE_IN_AIR,
            qp.MAV_LANDED_STATE_LANDING,
            qp.MAV_LANDED_STATE_ON_GROUND,
        ]
        hb = recv(conn, "HEARTBEAT", 2.0)
        assert not hb.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED
        pay = recv(conn, "PAYLOAD_STATE", 1.0)
        assert pay.z == pytest.approx(0.0, abs=1e-6)  # set down, resting
        pos = recv(conn, "LOCAL_POSITION_NED", 1.0)
        assert -pos.z == pytest.approx(0.08, abs=0.01)  # the quad on its gear
        # Beside the payload (0.3 m aimed at), not on it.
        assert math.hypot(pos.x - pay.x, pos.y - pay.y) == pytest.approx(0.3, abs=0.03)


def test_arming_refused_in_the_air_and_disarm_in_the_air_refused_unless_forced():
    with running_vehicle(VehicleConfig(spawn=Spawn(kind="hover"), truth=True)) as (_, conn):
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack.result == qp.MAV_RESULT_TEMPORARILY_REJECTED
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        assert ack.result == qp.MAV_RESULT_ACCEPTED
        # Falling, disarmed, not yet on the ground: arming refused.
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == qp.MAV_RESULT_TEMPORARILY_REJECTED


def test_arming_refused_in_offboard_without_a_signal_and_takeoff_below_the_cable_refused():
    with running_vehicle(LANDED) as (vehicle, conn):
        # OFFBOARD entered on the ground with a command stream, then the stream stops.
        stream_for_vehicle_time(conn, vehicle, 1.5, [0.0] * 4)
        send_motor(conn, [0.0] * 4)
        assert set_mode(conn, 6).result == qp.MAV_RESULT_ACCEPTED
        drain(conn, time.monotonic() + 1.0)
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == qp.MAV_RESULT_TEMPORARILY_REJECTED
        ack = command(conn, qp.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), ORIGIN_ALT_M + 0.3)
        assert ack.result == qp.MAV_RESULT_DENIED


def test_arming_refused_in_land_and_accepted_in_takeoff_as_px4_does():
    with running_vehicle(LANDED) as (_, conn):
        assert set_mode(conn, 4, 6).result == qp.MAV_RESULT_ACCEPTED  # AUTO.LAND
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == qp.MAV_RESULT_TEMPORARILY_REJECTED
        hb = recv(conn, "HEARTBEAT", 5.0)
        assert not hb.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED
        assert set_mode(conn, 4, 2).result == qp.MAV_RESULT_ACCEPTED  # AUTO.TAKEOFF
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == qp.MAV_RESULT_ACCEPTED


def test_hover_spawn_physics_is_bitwise_the_taut_only_integrator(plant):
    """The Physics seam with a hover spawn: the same commands give the same states, bit for
    bit, as quadpayload.sim.plant.integrate.Integrator (no regression in the paper reproduction)."""
    from quadpayload.sim.plant.integrate import Integrator
    from quadpayload.sim.plant.model import hover
    from quadpayload.sim.vehicle.hold import HoldController, design_hold_gain
    from quadpayload.sim.vehicle.physics import Physics

    spawn = Spawn(kind="hover", payload_position_nwu_m=(0.0, 0.0, 2.0), yaw_rad=0.3)
    physics = Physics(plant, spawn, 1e-3)
    x0 = hover(plant, (0.0, 0.0, 2.0)).x0.copy()
    x0[PSI] = 0.3
    reference = Integrator(plant, x0, dt_s=1e-3)
    ctl = HoldController(design_hold_gain(plant), plant.omega_max_rad_s, [0.3, -0.2, 2.4], 0.0)
    for _ in range(1000):  # 4 s at 250 Hz: moves, turns, climbs
        u = ctl.command(reference.x, 4e-3)
        physics.step(u, 4)
        reference.step(u, 4)
        assert physics.integrator.cable_taut
    assert np.array_equal(physics.x, reference.x)
    assert not np.array_equal(reference.x, x0)


def test_armed_on_the_ground_without_a_takeoff_disarms_after_com_disarm_prflt(plant, airframe):
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, read_params
    from quadpayload.sim.vehicle.flight_controller import FlightController
    from quadpayload.sim.vehicle.hold import design_hold_gain
    from quadpayload.sim.vehicle.physics import Physics

    params = read_params(DEFAULT_PARAMS_PATH).params.replace(COM_DISARM_PRFLT=3.0)
    spawn = Spawn(kind="landed")
    physics = Physics(plant, spawn, 1e-3)
    fc = FlightController(
        design_hold_gain(plant),
        airframe.omega_max_rad_s,
        airframe.model_order,
        params,
        physics.x,
        spawn,
    )
    assert fc.arm_disarm(True, False, 1.0) == qp.MAV_RESULT_ACCEPTED
    # Armed in HOLD on the ground: the rotors stay still and the vehicle stays landed.
    assert np.array_equal(fc.rotor_command(physics.x, 4e-3, physics.contact()), np.zeros(4))
    fc.update(3.99, physics.x)
    assert fc.armed
    fc.update(4.0, physics.x)
    assert not fc.armed
    assert any("no takeoff" in e.text for e in fc.drain_events())
