"""Motor-command sinks: PX4 motor order, refusal of bad commands, signing, on real UDP."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from quadpayload.bridge.flight.connection import open_link
from quadpayload.bridge.flight.outputs import (
    MavlinkMotorOutput,
    MotorCommandError,
    MotorOutput,
    SigningKeyError,
    check_command,
    model_speeds_from_px4,
    px4_command_from_model,
    setup_signing,
    signing_key,
)


@pytest.fixture
def link():
    """(bridge, vehicle) pymavlink connections over loopback on a port chosen at run time."""
    vehicle = open_link("udpin:127.0.0.1:0", source_system=1, source_component=1, dialect="common")
    port = vehicle.port.getsockname()[1]
    bridge = open_link(f"udpout:127.0.0.1:{port}", dialect="common")
    yield bridge, vehicle
    bridge.close()
    vehicle.close()


def _recv(conn, timeout=2.0):
    return conn.recv_match(type="SET_ACTUATOR_CONTROL_TARGET", blocking=True, timeout=timeout)


class TestMotorOrder:
    def test_paper_rotors_go_to_px4_motors_3_2_4_1(self, airframe):
        # paper rotors (front, left, rear, right) = PX4 motors (3, 2, 4, 1), 1-based
        u = px4_command_from_model([100.0, 200.0, 300.0, 400.0], airframe)
        np.testing.assert_allclose(u, [0.4, 0.2, 0.1, 0.3])

    def test_order_follows_the_rotor_parameters_not_a_table(self, airframe):
        import dataclasses

        swapped = dataclasses.replace(
            airframe, rotors=(airframe.rotors[2], *airframe.rotors[:2], airframe.rotors[3])
        )  # the front rotor is now PX4 motor 1
        u = px4_command_from_model([100.0, 200.0, 300.0, 400.0], swapped)
        assert u[0] == pytest.approx(0.1)

    def test_round_trip(self, airframe):
        omega = np.array([650.0, 700.0, 710.0, 690.0])
        back = model_speeds_from_px4(px4_command_from_model(omega, airframe), airframe)
        np.testing.assert_allclose(back, omega)

    def test_nan_speed_is_an_error_not_clipped(self, airframe):
        with pytest.raises(MotorCommandError):
            px4_command_from_model([700.0, math.nan, 700.0, 700.0], airframe)


class TestCheckCommand:
    @pytest.mark.parametrize(
        "bad",
        [[0.5, 0.5, 0.5], [0.5, 0.5, 0.5, 1.01], [0.5, -0.1, 0.5, 0.5], [0.5, math.inf, 0.5, 0.5]],
    )
    def test_refuses(self, bad):
        with pytest.raises(MotorCommandError):
            check_command(bad)

    def test_accepts_the_bounds(self):
        np.testing.assert_array_equal(check_command([0, 1, 0.5, 0.25]), [0, 1, 0.5, 0.25])


class TestMavlinkOutput:
    def test_fits_the_sink_interface(self, link):
        assert isinstance(MavlinkMotorOutput(link[0]), MotorOutput)

    def test_command_arrives_in_controls_0_to_3(self, link):
        bridge, vehicle = link
        out = MavlinkMotorOutput(bridge, target_system=1, target_component=1)
        out.send([0.1, 0.2, 0.3, 0.4])
        msg = _recv(vehicle)
        assert msg is not None
        np.testing.assert_allclose(msg.controls, [0.1, 0.2, 0.3, 0.4, 0, 0, 0, 0], atol=1e-7)
        assert (msg.target_system, msg.target_component, msg.group_mlx) == (1, 1, 0)
        assert msg.get_srcSystem() == 255 and msg.get_srcComponent() == 191

    def test_refused_command_sends_nothing(self, link):
        bridge, vehicle = link
        out = MavlinkMotorOutput(bridge)
        with pytest.raises(MotorCommandError):
            out.send([0.7, 0.7, float("nan"), 0.7])
        assert _recv(vehicle, timeout=0.3) is None
        assert out.sent == 0


class TestSigningAgainstOurVehicle:
    """The bridge's signing (``setup_signing``) as the simulated vehicle's links judge it:
    the vehicle counts every motor command it takes, and every packet its signing refuses."""

    @staticmethod
    def _bridge_to(vehicle, key: bytes | None):
        host, port = vehicle.links.links[0].local_address
        conn = open_link(f"udpout:{host}:{port}", dialect="common")
        if key is not None:
            setup_signing(conn, key)
        return conn

    @staticmethod
    def _until(condition, timeout_s: float = 3.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            time.sleep(0.005)
        return False

    def _send_and_judge(self, key_vehicle: bytes, key_bridge: bytes | None):
        from tests.vehicle_support import running_vehicle

        with running_vehicle(signing_key=key_vehicle) as (vehicle, _):
            stats = vehicle.links.links[0].stats
            taken0 = vehicle.counters["motor_messages"]
            refused0 = stats.unsigned_refused + stats.bad_signature_refused
            bridge = self._bridge_to(vehicle, key_bridge)
            try:
                MavlinkMotorOutput(bridge).send([0.7] * 4)
                judged = self._until(
                    lambda: (
                        vehicle.counters["motor_messages"] > taken0
                        or stats.unsigned_refused + stats.bad_signature_refused > refused0
                    )
                )
            finally:
                bridge.close()
            assert judged, "the vehicle never saw the command"
            return (vehicle.counters["motor_messages"] - taken0,
                    stats.unsigned_refused, stats.bad_signature_refused)  # fmt: skip

    def test_signed_commands_are_taken_by_a_vehicle_with_the_key(self):
        key = signing_key("correct horse battery staple")
        assert self._send_and_judge(key, key) == (1, 0, 0)

    def test_a_vehicle_with_another_key_refuses_them(self):
        taken, unsigned, bad = self._send_and_judge(
            signing_key("another passphrase"), signing_key("one passphrase")
        )
        assert (taken, unsigned) == (0, 0) and bad >= 1

    def test_unsigned_commands_are_refused_by_a_signing_vehicle(self):
        taken, unsigned, bad = self._send_and_judge(signing_key("k"), None)
        assert (taken, bad) == (0, 0) and unsigned >= 1


class TestSigningKey:
    def test_hex_key_is_taken_as_is(self):
        assert signing_key("ab" * 32) == bytes([0xAB] * 32)

    def test_passphrase_is_hashed_to_32_bytes(self):
        key = signing_key("secret")
        assert len(key) == 32 and key == signing_key(" secret\n") != signing_key("Secret")

    def test_empty_key_is_refused(self):
        with pytest.raises(SigningKeyError):
            signing_key("  ")
