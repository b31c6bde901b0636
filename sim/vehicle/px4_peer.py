"""PX4's side of the simulator protocol, in miniature: a stand-in for PX4 SITL's
``simulator_mavlink`` that tests and benchmarks fly the PX4 backend with where PX4 is not
built.

It connects to the backend over TCP as PX4 does, sends a HEARTBEAT and the HIL_STATE_QUATERNION
interval request, and answers every primary HIL_SENSOR with one HIL_ACTUATOR_CONTROLS
(``mode`` 1 | 128 when armed, ``flags`` 1 = lockstep), its clock set by the sensor's
``time_usec`` as PX4's is. Its controller is a plain cascade on what PX4 would have (gyro
from HIL_SENSOR, attitude and position from HIL_STATE_QUATERNION): altitude PD, attitude PD
and body-rate P, allocated through the airframe's mixer. It is a protocol peer, not PX4.
"""

from __future__ import annotations

import math
import socket
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.model import Plant, hover
from quadpayload.sim.plant.state import flip3
from quadpayload.sim.wire.dialect import mavlink as mav


@dataclass
class PeerSetpoint:
    """What the peer flies: an altitude (m above the start), and optionally a body-rate
    override (FRD, rad/s) in place of the attitude loop."""

    altitude_m: float = 0.0
    rates_frd_rad_s: tuple[float, float, float] | None = None
    armed: bool = False


@dataclass
class PeerLog:
    """Everything the peer received, by message type (for the tests' checks)."""

    messages: dict[str, list[Any]] = field(default_factory=dict)

    def add(self, msg: Any) -> None:
        self.messages.setdefault(msg.get_type(), []).append(msg)

    def of(self, name: str) -> list[Any]:
        return self.messages.get(name, [])


class Px4Peer:
    """Connects to a PX4 backend at ``address`` and flies ``setpoint``."""

    def __init__(self, address: tuple[str, int], airframe: Airframe, timeout_s: float = 10.0):
        self.sock = socket.create_connection(address, timeout=timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.mav = mav.MAVLink(None, 1, 1)
        self.airframe = airframe
        plant = Plant.from_airframe(airframe)
        self.omega_hover = float(np.mean(hover(plant).u0))
        # thrust/torques (FLU body) per squared rotor speed, model order
        self.mixer = plant.mixer[2:6]
        self.setpoint = PeerSetpoint()
        self.log = PeerLog()
        self.time_usec = 0
        self.answers = 0
        self._state: Any = None
        self._z0: float | None = None
        self._pending = b""
        self._send(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
        self._send(mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
            5e3, 0, 0, 0, 0, 0,
        ))  # fmt: skip

    def close(self) -> None:
        self.sock.close()

    def _send(self, msg: Any) -> None:
        self.sock.sendall(msg.pack(self.mav))

    def receive_until_sensor(self) -> Any:
        """Read until the next primary HIL_SENSOR (logging everything); return it."""
        while True:
            data = self.sock.recv(65536)
            if not data:
                raise ConnectionError("the backend closed the connection")
            sensor = None
            for msg in self.mav.parse_buffer(data) or []:
                self.log.add(msg)
                if msg.get_type() == "HIL_STATE_QUATERNION":
                    self._state = msg
                elif msg.get_type() == "HIL_SENSOR" and msg.id == 0:
                    sensor = msg
            if sensor is not None:
                self.time_usec = sensor.time_usec
                return sensor

    def controls(self, sensor: Any) -> list[float]:
        """PX4-order outputs in [0, 1] for this sensor sample (16 entries)."""
        out = [0.0] * 16
        if not self.setpoint.armed or self._state is None:
            return out
        st = self._state
        w, x, y, z = st.attitude_quaternion
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        alt = st.alt * 1e-3
        if self._z0 is None:
            self._z0 = alt
        vz_up = -st.vz * 1e-2
        g = self.airframe.gravity_m_s2
        m = self.airframe.quad_mass_kg + self.airframe.payload_mass_kg
        az = 2.0 * (self._z0 + self.setpoint.altitude_m - alt) - 2.5 * vz_up
        thrust = m * (g + max(-5.0, min(5.0, az))) / max(0.5, math.cos(roll) * math.cos(pitch))
        gyro = np.array([sensor.xgyro, sensor.ygyro, sensor.zgyro])
        if self.setpoint.rates_frd_rad_s is None:
            rate_sp = np.array([-6.0 * roll, -6.0 * pitch, 0.0])
        else:
            rate_sp = np.asarray(self.setpoint.rates_frd_rad_s, dtype=float)
        ix, iy, iz = self.airframe.inertia_kg_m2
        tau_frd = np.array([ix, iy, iz]) * 25.0 * (rate_sp - gyro)
        wrench_flu = np.array([thrust, *flip3(*tau_frd)])
        omega2 = np.linalg.solve(self.mixer, wrench_flu)
        omega = np.sqrt(np.clip(omega2, 0.0, None))
        u_model = np.clip(omega / self.airframe.omega_max_rad_s, 0.0, 1.0)
        for model_index, px4_index in enumerate(self.airframe.model_order):
            out[px4_index] = float(u_model[model_index])
        return out

    def answer(self, sensor: Any, controls: list[float] | None = None) -> None:
        """Send this step's HIL_ACTUATOR_CONTROLS (``controls`` overrides the controller)."""
        c = self.controls(sensor) if controls is None else controls
        mode = 1 | (128 if self.setpoint.armed else 0)
        self._send(mav.MAVLink_hil_actuator_controls_message(self.time_usec, c, mode, 1))
        self.answers += 1

    def fly(self, seconds: float) -> None:
        """Answer every sensor sample for ``seconds`` of vehicle time."""
        end = self.time_usec + round(seconds * 1e6)
        while True:
            sensor = self.receive_until_sensor()
            self.answer(sensor)
            if sensor.time_usec >= end:
                return
