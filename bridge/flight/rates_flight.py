"""The flight with body-rate and thrust setpoints (``quadpayload fly --output rates``).

:class:`RatesFlight` is :class:`~quadpayload.bridge.flight.flight.Flight` with the rates law
(:class:`~quadpayload.bridge.control.rates_law.RatesLaw`) in place of the rotor-speed law: the same
pre-stream (hover = zero body rates at the hover thrust), OFFBOARD request, bumpless
engagement, envelope, hand-back and logs; its commands ``[p, q, r (FRD, rad/s), T]`` go to
:class:`~quadpayload.bridge.flight.outputs_rates.MavlinkRatesOutput` as SET_ATTITUDE_TARGET
and PX4's rate loop flies the rotors. The internals log's rotor columns then hold the command
``[p, q, r, T]``.

Live re-synthesis is not offered on this path: a physics parameter change is logged and the
gains are kept (the rates design is a different synthesis problem; see docs/synthesis.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadpayload.bridge.control.rates_law import RatesLaw, rates_feedforward
from quadpayload.bridge.flight.flight import Flight
from quadpayload.bridge.flight.outcome import FlightStop
from quadpayload.bridge.flight.telemetry import TelemetryError
from quadpayload.firmware_params import RateLoopParams
from quadpayload.sim.plant.state import PAYLOAD_POSITION


class RatesFlight(Flight):
    """A flight on the rates plant (see the module docstring).

    Parameters
    ----------
    rates_design
        :class:`~quadpayload.bridge.control.rates_synthesis.RatesDesign` for this airframe
        and rate loop.
    *args, **kwargs
        As :class:`~quadpayload.bridge.flight.flight.Flight` (``gains`` =
        ``rates_design.result``); ``resynthesize`` is always off.
    """

    def __init__(self, *args: Any, rates_design: Any, **kwargs: Any) -> None:
        self.rates_design = rates_design
        self.rate_params: RateLoopParams = rates_design.rates
        kwargs["resynthesize"] = False
        super().__init__(*args, **kwargs)
        self.rates_law = RatesLaw(rates_design.result.K, self.rate_params.rate_max_rad_s)
        self.hover_px4 = np.array([0.0, 0.0, 0.0, rates_design.hover_thrust])
        self._last_cmd_px4 = self.hover_px4

    def _warm_up(self) -> None:
        from quadpayload.sim.plant.model import hover

        h = hover(self.plant, (0.0, 0.0, 1.0))
        ref, duration = self.mission.build(self.plant, h.x0[PAYLOAD_POSITION])
        law = RatesLaw(self.rates_design.result.K, self.rates_design.rates.rate_max_rad_s)
        v0 = self._feedforward(h.x0, h.u0)
        law.engage(0.0, h.x0, h.x0, v0, v0)
        for t in (0.0, 0.5 * duration, duration):
            s = ref.sample(t)
            law.update(t, h.x0, s.x_d, self._feedforward(s.x_d, s.u_d))

    def _feedforward(self, x_d: np.ndarray, u_d: np.ndarray) -> np.ndarray:
        return rates_feedforward(x_d, u_d, self.airframe, self.rates_design.rates)

    def _engage(self) -> None:
        from quadpayload.sim.plant.model import hover

        x = self._state()
        start = x[PAYLOAD_POSITION]
        self._ref, self._duration_s = self.mission.build(self.plant, start)
        self._start_m = start
        self._t0 = self.vehicle_t_s
        h = hover(self.plant, tuple(float(v) for v in start))
        v_d = self._feedforward(h.x0, h.u0)
        self.rates_law.engage(0.0, x, h.x0, v_d, np.asarray(self._last_cmd_px4, dtype=float))
        self.phase = "engaged"
        self._event("engaged", start_m=start, mission=self.mission.kind,
                    duration_s=self._duration_s, design=self.gains.design, output="rates",
                    airframe_hash=self.gains.airframe_hash, vehicle_t0_s=self._t0,
                    state_source="truth")  # fmt: skip
        self.say(f"engaged: flying the {self.mission.kind} mission ({self._duration_s:g} s) "
                 f"with the {self.gains.design} rates design")  # fmt: skip

    def _control_step(self, arrived: float) -> None:
        try:
            x = self._state()
        except TelemetryError as exc:
            raise FlightStop("stale telemetry", str(exc)) from None
        t_m = self.mission_time_s
        sample = self._ref.sample(t_m)
        self._check_envelope(t_m, x, sample.x_d)
        v_d = self._feedforward(sample.x_d, sample.u_d)
        cmd = self.rates_law.update(t_m, x, sample.x_d, v_d)
        self._send(cmd)
        latency = self.clock() - arrived
        self.latency_s.append(latency)
        self.steps += 1
        if self.internals is not None:
            self.internals.write(t_m, x, sample.x_d, self.rates_law.last_ebar, cmd, latency,
                                 self.gain_version, self.rates_law.last_du,
                                 self.rates_law.saturated)  # fmt: skip
        self._check_arrival(t_m, x, sample.x_d)

    def _check_arrival(self, t_m: float, x: np.ndarray, x_d: np.ndarray) -> None:
        if t_m < self._duration_s:
            return
        error = float(np.linalg.norm(x[PAYLOAD_POSITION] - x_d[PAYLOAD_POSITION]))
        if error > self.config.arrival_tolerance_m:
            raise FlightStop("off target", f"mission ended after {t_m:.2f} s with the payload "
                        f"{error:.2f} m from the reference (arrival tolerance "
                        f"{self.config.arrival_tolerance_m:g} m)")  # fmt: skip
        raise FlightStop("mission complete", f"mission complete after {t_m:.2f} s, "
                    f"{100 * error:.1f} cm from the reference")  # fmt: skip


def vehicle_rate_params(session: Any, say: Any) -> RateLoopParams:
    """The vehicle's rate-loop parameters (PX4 names); PX4's defaults where it lacks any."""
    from quadpayload.firmware_params import SCHEMA

    values = {name: v for name, (v, _t) in session.params.values.items()}
    rate_names = [n for n in SCHEMA if n.startswith(("MC_", "IMU_", "THR_MDL"))]
    missing = [n for n in rate_names if n not in values]
    if missing:
        say(f"the vehicle does not report {', '.join(missing)}: PX4's defaults assumed")
    return RateLoopParams.from_params(values)


def fly_rates(
    args: Any,
    session: Any,
    config: Any,
    mission: Any,
    log_dir: Any,
    say: Any,
    pin_cpus: Any = None,
) -> int:
    """``fly --output rates`` after the connection: design, output, flight, outcome.

    ``pin_cpus()`` (the command's CPU pinning) is called after the synthesis, which must not
    run pinned.
    """
    import json
    import math

    from quadpayload.bridge.control.rates_synthesis import DEFAULT_MOTOR_TAU_S, synthesize_rates
    from quadpayload.bridge.flight.config import FlightError
    from quadpayload.bridge.flight.gains_cache import GainsCache
    from quadpayload.bridge.flight.outputs_rates import MavlinkRatesOutput
    from quadpayload.bridge.flight.priority import set_realtime_priority

    tau = DEFAULT_MOTOR_TAU_S if args.motor_tau is None else float(args.motor_tau)
    if not (math.isfinite(tau) and 0.0 <= tau <= 1.0):
        session.conn.close()
        raise FlightError(f"--motor-tau must be within 0 .. 1 s, got {tau:g}")
    rates = vehicle_rate_params(session, say)
    design_name = args.design
    if design_name not in ("mixed", "hinf", "h2", "lqr"):
        # robust-mixed (fly's default) is a motor-level design: its rates counterpart is mixed.
        say(f"--output rates: the {design_name} design is motor-level; flying the mixed rates "
            "design")  # fmt: skip
        design_name = "mixed"
    say(f"rates design: {design_name} through PX4's rate loop (IMU_GYRO_RATEMAX "
        f"{rates.loop_rate_hz:g} Hz, THR_MDL_FAC {rates.thrust_model_factor:g}, rotor lag "
        f"{1e3 * tau:g} ms) ...")  # fmt: skip
    design = synthesize_rates(design_name, session.airframe, rates, tau)
    worst = min(m["min_return_difference"] for m in design.certificate["margins"].values())
    say(f"rates gains certified: slowest closed-loop pole {design.certificate['abscissa']:.3g} "
        f"1/s, smallest input return difference {worst:.2f}")  # fmt: skip
    if log_dir is not None:
        design.save(log_dir / "gains_rates.json")
    if pin_cpus is not None:
        pin_cpus()
    if args.rt_priority:
        if not 1 <= args.rt_priority <= 99:
            raise FlightError("--rt-priority must be within 1 .. 99")
        if set_realtime_priority(args.rt_priority):
            say(f"control loop at SCHED_FIFO priority {args.rt_priority}")
    output = MavlinkRatesOutput(session.conn, session.conn.target_system,
                                session.conn.target_component, rates.rate_max_rad_s)  # fmt: skip
    try:
        flight = RatesFlight(session.conn, session.params, design.result, mission, output,
                             config, log_dir, GainsCache(args.gains_cache), say,
                             rates_design=design)  # fmt: skip
        outcome = flight.run()
    finally:
        output.close()
        if session.tlog is not None:
            session.tlog.close()
        session.conn.close()
    if log_dir is not None:
        (log_dir / "outcome.json").write_text(json.dumps({
            "reason": outcome.reason, "message": outcome.message, "output": "rates",
            "handed_back": outcome.handed_back, "steps": outcome.steps,
            "gain_swaps": outcome.gain_swaps}, indent=2) + "\n")  # fmt: skip
    if outcome.reason == "interrupted":
        return 130
    return 0 if outcome.ok else 1
