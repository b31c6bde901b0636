"""The runtime's measuring side: the airframe that flies, the ESCs' view of a command, the
sensor models' samples on the vehicle clock, the cable encoder's messages, the truth log.

:class:`Sensing` is what :class:`quadpayload.sim.vehicle.runtime.VehicleRuntime` asks when it
builds the physics, steps it and emits telemetry; the models themselves are in
:mod:`quadpayload.sim.vehicle.sensors`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from quadpayload.firmware_params import Airframe, ParamSet, QuadPayloadError, read_params
from quadpayload.sim.plant import drag
from quadpayload.sim.plant.model import Plant
from quadpayload.sim.plant.sensing.actuators import quantize_command, rotors_with_error
from quadpayload.sim.plant.sensing.cable_encoder import CABLE_SENSOR_COMPONENT
from quadpayload.sim.plant.sensing.realism import apply_realism, realism_of
from quadpayload.sim.vehicle import streams
from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.vehicle.physics import Physics
from quadpayload.sim.vehicle.sensors.suite import SensorSuite
from quadpayload.sim.wire.dialect import mavlink as mav
from quadpayload.sim.wire.tlog import TlogWriter


def served_params(
    params: ParamSet, realism: str | None, imu_noise_std: tuple[float, float] | None
) -> ParamSet:
    """The parameters the vehicle serves: ``--realism``'s preset over the file's ``SIM_*``
    values (None: the file's; the quad's drag from :data:`quadpayload.sim.plant.drag.PRESETS`),
    ``--imu-noise`` over the IMU's white noise."""
    try:
        params = apply_realism(params, realism)
    except ValueError as exc:
        raise QuadPayloadError(str(exc)) from None
    if realism is not None:
        params = params.replace(**{drag.PARAM: drag.PRESETS[realism]})
    if imu_noise_std is not None:
        sa, sg = imu_noise_std
        params = params.replace(SIM_ACC_NOISE=sa, SIM_GYR_NOISE=sg)
    return params


class Sensing:
    """Sensor suite, true airframe and truth log of one vehicle.

    Parameters
    ----------
    params
        The served parameters (their ``SIM_*`` values set the models).
    config
        The vehicle's :class:`quadpayload.sim.vehicle.runtime.VehicleConfig`: its
        ``true_params_path`` (``--true-params``: the airframe that flies; None: the served one),
        ``seed`` (every model's noise), ``truth`` (``--truth``: PAYLOAD_STATE on the links;
        without it the truth goes to ``tlog`` only, at PAYLOAD_STATE's onboard rate, every step
        in lockstep) and ``lockstep``.
    tlog
        The vehicle's own ``.tlog``, or None.
    sys_id, comp_id
        The source of the truth log's packets.
    """

    def __init__(
        self, params: ParamSet, config: Any, tlog: TlogWriter | None, sys_id: int, comp_id: int
    ) -> None:
        path = config.true_params_path
        self.true_params = read_params(path).params if path else None
        self.realism = realism_of(params)
        self.quad_drag_n_s_m = float(params[drag.PARAM])
        self.suite = SensorSuite(self.realism, config.seed)
        self._actuated: tuple[tuple, np.ndarray] | None = None  # (command key, ESC output)
        self._tlog = tlog
        self._truth_log: tuple[streams.StreamSchedule, mav.MAVLink] | None = None
        if tlog is not None and not config.truth:
            rate = {"PAYLOAD_STATE": streams.ONBOARD_RATES_HZ["PAYLOAD_STATE"]}
            self._truth_log = (
                streams.StreamSchedule(rate, ("PAYLOAD_STATE",) if config.lockstep else ()),
                mav.MAVLink(None, sys_id, comp_id),
            )

    # ------------------------------------------------------------------ the airframe
    def physics_plant(self, params: ParamSet) -> Plant:
        """The plant that flies: the true airframe (or the served one) with the rotors'
        coefficient error of ``params``' SIM_CT_ERR / SIM_KM_ERR."""
        r = realism_of(params)
        base = self.true_params if self.true_params is not None else params
        return Plant.from_airframe(
            Airframe.from_params(rotors_with_error(base, r.ct_error, r.km_error))
        )

    def params_changed(self, params: ParamSet, name: str, physics: Physics) -> None:
        """A ``SIM_*`` parameter changed: rebuild the models, retune the physics."""
        self.realism = realism_of(params)
        self.quad_drag_n_s_m = float(params[drag.PARAM])
        self.suite.configure(self.realism)
        physics.set_motor_lag(self.realism.motor_tau_s)
        if self.suite.wind is None:
            physics.set_payload_force(np.zeros(3))
        if self.quad_drag_n_s_m == 0.0:
            physics.set_quad_drag(0.0, np.zeros(3))
        if name in ("SIM_CT_ERR", "SIM_KM_ERR"):
            physics.set_plant(self.physics_plant(params))

    def actuated(self, omega_cmd: np.ndarray, om_cmd: float, om_true: float) -> np.ndarray:
        """What the ESCs make of a rotor-speed command: the normalized command u (the
        autopilot's omega / ``om_cmd``) quantized to SIM_MOT_STEPS, driving the true rotors
        (``om_true`` at full command, their own QP_OMEGA_MAX under --true-params)."""
        steps = self.realism.motor_steps
        if steps == 0 and om_cmd == om_true:
            return omega_cmd
        # The command is held over many chunks (OFFBOARD, the hold loop's divider): reuse
        # the last result while the command and the rotors are the same.
        key = (omega_cmd.tobytes(), om_cmd, steps, om_true)
        if self._actuated is not None and self._actuated[0] == key:
            return self._actuated[1]
        out = quantize_command(omega_cmd, om_cmd, steps, om_true / om_cmd)
        self._actuated = (key, out)
        return out

    def air_forces(self, physics: Physics, dt_s: float) -> None:
        """Advance the wind ``dt_s``; set its drag on the payload (SIM_DRAG_PAY, held over the
        next ``dt_s``) and the air the quad's drag (SIM_DRAG_QUAD, evaluated by the integrator
        at every stage) meets: the gusty air where the wind model runs, else the mean wind."""
        wind = self.suite.wind
        if wind is not None:
            it = physics.integrator
            physics.set_payload_force(
                wind.payload_force_n(dt_s, it.payload_position_m, it.payload_velocity_m_s)
            )
        k = self.quad_drag_n_s_m
        if k > 0.0:
            r = self.realism
            air = wind.air_nwu_m_s if wind is not None else (r.wind_north_m_s, -r.wind_east_m_s, 0)
            physics.set_quad_drag(k, air)

    def measured_omega_px4(self, exact: np.ndarray) -> np.ndarray:
        """The ESCs' measured speeds (esc.Status): ``exact`` when the ESC model is exact (or
        before its first reading), else the newest ESC reading."""
        reading = self.suite.esc_reading()
        if self.suite.esc_exact or reading is None:
            return exact
        return reading.omega_rad_s

    # ------------------------------------------------------------------ each telemetry pass
    def sample(
        self,
        now_s: float,
        streams_due: bool,
        truth_snapshot: Callable[[bool], tm.Snapshot],
        omega_px4: Callable[[], np.ndarray],
        links: Sequence[Any],
    ) -> tm.Snapshot | None:
        """Sample the models that are due, send the encoder readings that became visible, log
        the truth; return the truth snapshot, or None if nothing needed one this tick."""
        suite = self.suite
        wants = suite.wants(now_s, streams_due)
        truth_due = self._truth_log is not None and bool(self._truth_log[0].due(now_s))
        if not (streams_due or truth_due or any(wants)):
            self._send_cable(suite.cable_readings(now_s), links)
            return None
        # q'' (the accelerometer, the cable tension) only when a message or the IMU needs it.
        truth = truth_snapshot(streams_due or truth_due or wants[0])
        if any(wants):
            suite.take(truth, wants, omega_px4())
        self._send_cable(suite.cable_readings(now_s), links)
        if truth_due:
            _, enc = self._truth_log
            self._tlog.write_packet(tm.payload_state(truth).pack(enc))
            enc.seq = (enc.seq + 1) % 256
        return truth

    def reported(self, truth: tm.Snapshot, now_s: float) -> tm.Snapshot:
        """``truth`` with the estimate and the ESC reading the messages carry."""
        return truth.attach(self.suite.estimate_at(now_s), self.suite.esc_reading())

    @staticmethod
    def _send_cable(readings: list, links: Sequence[Any]) -> None:
        """CABLE_SENSOR from the encoder's own component, on the onboard links."""
        for r in readings:
            msg = tm.cable_sensor(r)
            for link in links:
                if link.spec.mode == "onboard":
                    link.broadcast(msg, CABLE_SENSOR_COMPONENT)
