"""The payload physics as a simulator for real PX4 SITL firmware (``sim --px4-backend``).

PX4's ``simulator_mavlink`` module connects as a TCP client to the simulator on port 4560
(PX4-Autopilot ``src/modules/simulation/simulator_mavlink``). The protocol, as that module
reads it:

- PX4 sends a HEARTBEAT when it connects and asks for HIL_STATE_QUATERNION with
  SET_MESSAGE_INTERVAL; from then on it sends HIL_ACTUATOR_CONTROLS (``controls[i]`` = PX4
  output i, motors normalized to [0, 1]; ``mode`` bit 128 = armed; ``flags`` bit 0 =
  lockstep) whenever its outputs update.
- The simulator sends HIL_SENSOR (IMU, mag, baro; ``id`` 0 is the primary IMU, whose
  ``time_usec`` *sets PX4's clock* in lockstep), HIL_GPS and HIL_STATE_QUATERNION (ground
  truth), each stamped with the physics time.
- Lockstep: PX4's time advances only with HIL_SENSOR; the simulator steps only when PX4's
  actuator message for the step has arrived. Before PX4's first HIL_ACTUATOR_CONTROLS (its
  mixers are not running yet) the simulator steps freely, as Gazebo's plugin does.

Motor outputs are ESC signals: PX4's allocator turns relative thrust t into the output s
through its thrust model ``t = (1 - THR_MDL_FAC) s + THR_MDL_FAC s^2``, and the ESC turns the
rotor at ``omega = s omega_max``, so the plant's quadratic rotor (thrust ``CT s^2``) matches
PX4's model with ``THR_MDL_FAC = 1`` (set it so on the PX4 side, docs/px4_sitl.md; the curve
itself is :mod:`quadpayload.sim.wire.px4_thrust`'s, used by the DDS path). Model rotor i is
driven by PX4 output ``model_order[i]`` (from the ``CA_ROTOR{n}_PX/PY`` geometry,
:attr:`quadpayload.firmware_params.Airframe.model_order`).
"""

from __future__ import annotations

import logging
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe, QuadPayloadError, read_params
from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.vehicle.flight_controller import Spawn
from quadpayload.sim.vehicle.hil_sensors import (
    FIELDS_BARO,
    FIELDS_IMU,
    FIELDS_MAG,
    HilNoise,
    hil_gps,
    hil_sensor,
    hil_state_quaternion,
)
from quadpayload.sim.vehicle.physics import Physics
from quadpayload.sim.vehicle.sensing import Sensing, served_params
from quadpayload.sim.wire.dialect import mavlink as mav
from quadpayload.sim.wire.tlog import TlogWriter

log = logging.getLogger(__name__)

#: PX4 SITL's simulator port.
DEFAULT_PORT = 4560
#: HIL_ACTUATOR_CONTROLS.mode bit: the vehicle is armed.
MODE_FLAG_ARMED = 128
#: HIL_ACTUATOR_CONTROLS.flags bit: PX4 runs in lockstep.
FLAG_LOCKSTEP = 1


class Px4BackendError(QuadPayloadError):
    """The PX4 side did not connect, stopped answering, or sent what cannot be flown."""


class Px4Disconnected(Px4BackendError):
    """PX4 closed the connection: the normal end of a SITL run."""


@dataclass(frozen=True)
class Px4BackendConfig:
    """Everything ``quadpayload sim --px4-backend`` sets.

    Attributes
    ----------
    params_path
        ``.params`` file of the airframe (the shipped one if None).
    host, port
        Where to listen for PX4 (TCP; PX4 connects to localhost:4560).
    step_s
        Vehicle time per HIL_SENSOR, s (PX4 expects 250 Hz: 0.004).
    physics_dt_s
        Physics step, s (the step is split into ``step_s / physics_dt_s`` of them).
    mag_baro_period_s, gps_period_s, state_period_s
        Periods of the magnetometer/baro fields, HIL_GPS and HIL_STATE_QUATERNION, s.
    noise
        Sensor noise.
    seed
        Seed of the noise generator (a run is deterministic for a given seed and the
        actuator messages it receives).
    spawn
        Start condition (PX4 SITL starts landed).
    lockstep
        Wait for PX4's actuator message of each step (after the first one).
    actuator_timeout_s
        Wall time to wait for an actuator message in lockstep before giving up, s.
    connect_timeout_s
        Wall time to wait for PX4 to connect (None: forever).
    duration_s
        Stop after this much vehicle time (None: until PX4 disconnects).
    truth
        Also send PAYLOAD_STATE (PX4 ignores it; our own tools and logs read it).
    tlog_path
        Record every packet both ways.
    realism
        The vehicle's actuator and wind presets (``ideal``, ``nominal``, ``harsh``; None: the
        ``.params`` file's ``SIM_*`` values): rotor lag, command quantization, coefficient
        error and wind, as ``quadpayload sim`` flies them (:mod:`quadpayload.sim.vehicle.
        sensing`). PX4's sensors are this module's own (:mod:`hil_sensors`).
    true_params_path
        Fly a true airframe that differs from the ``.params`` file (``--true-params``).
    """

    params_path: Path | None = None
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    step_s: float = 0.004
    physics_dt_s: float = 0.001
    mag_baro_period_s: float = 0.02
    gps_period_s: float = 0.1
    state_period_s: float = 0.004
    noise: HilNoise = field(default_factory=HilNoise)
    seed: int = 0
    spawn: Spawn = field(default_factory=Spawn)
    lockstep: bool = True
    actuator_timeout_s: float = 10.0
    connect_timeout_s: float | None = None
    duration_s: float | None = None
    truth: bool = True
    tlog_path: Path | None = None
    realism: str | None = None
    true_params_path: Path | None = None

    def __post_init__(self) -> None:
        n = self.step_s / self.physics_dt_s
        if not (self.physics_dt_s > 0 and self.step_s > 0 and abs(n - round(n)) < 1e-9):
            raise Px4BackendError(
                f"step_s ({self.step_s}) must be a whole number of physics steps "
                f"({self.physics_dt_s})"
            )
        if not 0 <= self.port <= 65535:
            raise Px4BackendError(f"port must be 0..65535, got {self.port}")


def rotor_speed_fraction(outputs: np.ndarray) -> np.ndarray:
    """omega / omega_max of PX4's motor outputs (ESC signals): clipped to [0, 1], a NaN
    motor stopped."""
    u = np.asarray(outputs, dtype=float)
    return np.clip(np.where(np.isfinite(u), u, 0.0), 0.0, 1.0)


class Px4Backend:
    """The physics behind PX4 SITL's simulator interface (see the module docstring)."""

    def __init__(self, config: Px4BackendConfig = Px4BackendConfig()) -> None:
        self.config = config
        path = config.params_path or DEFAULT_PARAMS_PATH
        params = served_params(read_params(path).params, config.realism, None)
        self.airframe = Airframe.from_params(params)
        # The airframe that flies: the true one, with the presets' rotor lag, quantization,
        # coefficient error and wind (the vehicle's own models).
        self.sensing = Sensing(params, config, None, 1, 1)
        self.plant = self.sensing.physics_plant(params)
        self.physics = Physics(
            self.plant, config.spawn, config.physics_dt_s, self.sensing.realism.motor_tau_s
        )
        self.origin = tm.Origin(
            int(params["SIH_LOC_LAT0"]), int(params["SIH_LOC_LON0"]), float(params["SIH_LOC_H0"])
        )
        self.rng = np.random.default_rng(config.seed)
        self.mav = mav.MAVLink(None, 1, 1)
        self.mav.robust_parsing = True
        self.tlog = TlogWriter(config.tlog_path) if config.tlog_path else None
        self.steps = 0
        self.armed = False
        self.lockstep_active = False
        self.rotor_cmd_rad_s = np.zeros(4)
        self.counters = {
            "actuator_messages": 0,
            "refused_actuator_messages": 0,
            "sent": 0,
            "free_steps": 0,  # before PX4's first actuator message (or without lockstep)
            "lockstep_steps": 0,  # each waited for its own actuator message
        }
        # model_order[i]: the PX4 motor of model rotor i (argsort: model rotor of PX4 motor i)
        self._model_order = np.asarray(self.airframe.model_order)
        self._sock: socket.socket | None = None
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._server.bind((config.host, config.port))
        except OSError as exc:
            self._server.close()
            raise Px4BackendError(
                f"cannot listen on {config.host}:{config.port} ({exc.strerror}); is another "
                "simulator running? use --port"
            ) from None
        self._server.listen(1)

    @property
    def address(self) -> tuple[str, int]:
        """The (host, port) the backend listens on."""
        return self._server.getsockname()[:2]

    @property
    def now_s(self) -> float:
        return self.steps * self.config.step_s

    # ------------------------------------------------------------------ connection
    def accept(self) -> None:
        """Wait for PX4 to connect (``connect_timeout_s``)."""
        self._server.settimeout(self.config.connect_timeout_s)
        try:
            sock, peer = self._server.accept()
        except TimeoutError:
            raise Px4BackendError(
                f"PX4 did not connect to {self.address[0]}:{self.address[1]} within "
                f"{self.config.connect_timeout_s:g} s; start it with `make px4_sitl none` "
                "(PX4_SIM_MODEL as docs/px4_sitl.md says)"
            ) from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock
        log.info("PX4 connected from %s:%d", *peer[:2])

    def close(self) -> None:
        for s in (self._sock, self._server):
            if s is not None:
                s.close()
        if self.tlog is not None:
            self.tlog.close()

    def _send(self, msg: mav.MAVLink_message) -> None:
        buf = msg.pack(self.mav)
        if self.tlog is not None:
            self.tlog.write_packet(buf)
        try:
            self._sock.sendall(buf)
        except OSError as exc:
            raise Px4Disconnected(f"PX4 closed the simulator connection ({exc.strerror})") from None
        self.counters["sent"] += 1

    def _receive(self, timeout_s: float) -> list[Any]:
        """Messages that arrive within ``timeout_s`` (at least one read if data waits)."""
        self._sock.settimeout(timeout_s)
        try:
            data = self._sock.recv(65536)
        except TimeoutError:
            return []
        except OSError as exc:
            raise Px4Disconnected(f"PX4 closed the simulator connection ({exc.strerror})") from None
        if not data:
            raise Px4Disconnected("PX4 closed the simulator connection")
        msgs = self.mav.parse_buffer(data) or []
        if self.tlog is not None:
            for msg in msgs:
                self.tlog.write_packet(msg.get_msgbuf())
        return msgs

    # ------------------------------------------------------------------ the loop
    def snapshot(self) -> tm.Snapshot:
        af = self.airframe
        return tm.Snapshot(
            time_s=self.now_s,
            x=self.physics.x.copy(),
            qdd=self.physics.accelerations(),
            u_px4=self.physics.omega[np.argsort(self._model_order)] / af.omega_max_rad_s,
            cable_length_m=self.physics.cable_distance_m,
            payload_mass_kg=af.payload_mass_kg,
            gravity_m_s2=af.gravity_m_s2,
            origin=self.origin,
            ext_force_n=self.physics.integrator.ext_force_n.copy(),
        )

    def send_sensors(self) -> None:
        """The messages of this instant: HIL_SENSOR always, the others at their periods."""
        cfg, s = self.config, self.snapshot()
        fields = FIELDS_IMU
        if self._due(cfg.mag_baro_period_s):
            fields |= FIELDS_MAG | FIELDS_BARO
        self._send(hil_sensor(s, self.rng, cfg.noise, fields))
        if self._due(cfg.gps_period_s):
            self._send(hil_gps(s, self.rng, cfg.noise))
        if self._due(cfg.state_period_s):
            self._send(hil_state_quaternion(s))
            if cfg.truth:
                self._send(tm.payload_state(s))

    def _due(self, period_s: float) -> bool:
        k = max(1, round(period_s / self.config.step_s))
        return self.steps % k == 0

    def apply(self, msg: Any) -> bool:
        """Take one HIL_ACTUATOR_CONTROLS; False (and counted) if it cannot be flown."""
        controls = np.asarray(msg.controls, dtype=float)[: len(self._model_order)]
        if not np.all(np.isfinite(controls)) or np.any(controls < -1.0) or np.any(controls > 1.0):
            self.counters["refused_actuator_messages"] += 1
            return False
        self.counters["actuator_messages"] += 1
        self.armed = bool(msg.mode & MODE_FLAG_ARMED)
        self.lockstep_active = bool(msg.flags & FLAG_LOCKSTEP) and self.config.lockstep
        if not self.armed:
            self.rotor_cmd_rad_s = np.zeros(len(controls))
            return True
        frac = rotor_speed_fraction(controls)
        omega_max = self.airframe.omega_max_rad_s
        self.rotor_cmd_rad_s = self.sensing.actuated(
            frac[self._model_order] * omega_max, omega_max, self.plant.airframe.omega_max_rad_s
        )
        return True

    def _wait_for_actuators(self) -> None:
        """Lockstep: read until this step's HIL_ACTUATOR_CONTROLS has arrived."""
        deadline = time.monotonic() + self.config.actuator_timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise Px4BackendError(
                    f"PX4 sent no HIL_ACTUATOR_CONTROLS for {self.config.actuator_timeout_s:g} s "
                    f"after the sensors of t = {self.now_s:.3f} s: PX4 stopped (or is not in "
                    "lockstep); the simulation stops here"
                )
            for msg in self._receive(left):
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and self.apply(msg):
                    return

    def _poll(self) -> None:
        for msg in self._receive(0.0 if self.lockstep_active else 1e-4):
            if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                self.apply(msg)

    def step(self) -> None:
        """One step: sensors out, PX4's answer in (lockstep), physics on by ``step_s``."""
        self.send_sensors()
        if self.lockstep_active:
            self._wait_for_actuators()
            self.counters["lockstep_steps"] += 1
        else:
            self._poll()
            self.counters["free_steps"] += 1
        n = round(self.config.step_s / self.config.physics_dt_s)
        self.sensing.air_forces(self.physics, self.config.step_s)
        self.physics.step(self.rotor_cmd_rad_s, n)
        self.steps += 1

    def run(self) -> dict[str, Any]:
        """Accept PX4 and step until it disconnects or ``duration_s``; return counters."""
        if self._sock is None:
            self.accept()
        try:
            while self.config.duration_s is None or self.now_s < self.config.duration_s - 1e-12:
                try:
                    self.step()
                except Px4Disconnected as exc:
                    log.info("%s at t = %.3f s", exc, self.now_s)
                    break
        finally:
            self.close()
        return {"vehicle_time_s": self.now_s, "steps": self.steps, **self.counters}
