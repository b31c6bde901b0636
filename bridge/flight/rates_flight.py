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

    commands_rotor_speeds = False
    design_label = "rates design"

    def _hover_command(self, plant: Any) -> np.ndarray:
        """Zero body rates at the hover thrust of ``plant``."""
        from quadpayload.sim.plant.model import hover

        h = hover(plant)
        return self._feedforward(h.x0, h.u0)

    def _engage_law(self, x: np.ndarray, h: Any) -> None:
        v_d = self._feedforward(h.x0, h.u0)
        self.rates_law.engage(0.0, x, h.x0, v_d, np.asarray(self._last_cmd_px4, dtype=float))

    def _engaged_fields(self) -> dict[str, Any]:
        return {"output": "rates"}

    def _law_step(self, t_m: float, x: np.ndarray, sample: Any) -> tuple:
        v_d = self._feedforward(sample.x_d, sample.u_d)
        cmd = self.rates_law.update(t_m, x, sample.x_d, v_d)
        law = self.rates_law
        return cmd, cmd, law.last_ebar, law.last_du, law.saturated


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
    estimated: Any = None,
) -> int:
    """``fly --output rates`` after the connection: design, output, flight, outcome.

    ``pin_cpus()`` (the command's CPU pinning) is called after the synthesis, which must not
    run pinned. ``estimated`` (:func:`.state_estimate.for_session` with ``esc_only``): fly on
    the estimate; None: on the truth.
    """
    import math

    from quadpayload.bridge.control.rates_synthesis import DEFAULT_MOTOR_TAU_S, synthesize_rates
    from quadpayload.bridge.flight.config import FlightError
    from quadpayload.bridge.flight.gains_cache import GainsCache
    from quadpayload.bridge.flight.outcome import exit_code, write_outcome
    from quadpayload.bridge.flight.outputs_rates import MavlinkRatesOutput
    from quadpayload.bridge.flight.priority import apply_rt_priority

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
    apply_rt_priority(args.rt_priority, say)
    output = MavlinkRatesOutput(session.conn, session.conn.target_system,
                                session.conn.target_component, rates.rate_max_rad_s)  # fmt: skip
    try:
        flight = RatesFlight(session.conn, session.params, design.result, mission, output,
                             config, log_dir, GainsCache(args.gains_cache), say,
                             rates_design=design, estimated=estimated)  # fmt: skip
        outcome = flight.run()
    finally:
        output.close()
        if session.tlog is not None:
            session.tlog.close()
        session.conn.close()
    write_outcome(log_dir, outcome, output="rates")
    return exit_code(outcome)
