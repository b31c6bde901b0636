"""The flight: telemetry -> state -> law -> motor commands, from engagement to hand-back.

One thread runs the loop; every control step is triggered by the telemetry that closes a
vehicle tick (PAYLOAD_STATE, sent after ATTITUDE of the same instant), so the law always runs
on the newest state and the loop latency is measured from that message's arrival to the
command leaving. The law's time is the vehicle's (PAYLOAD_STATE ``time_usec``), which makes
the loop deterministic in lockstep and correct in real time.

Phases:

1. **pre-stream**: hover commands (the airframe's hover speeds, PX4 order) on every tick, for
   ``pre_stream_s`` of vehicle time (PX4 accepts OFFBOARD only after > 2 Hz for 1 s);
2. **OFFBOARD** (and arm, if the vehicle is not armed);
3. **engaged**: the law takes over bumplessly (its first command equals the hover command
   being applied) and flies the mission, with feed-forward from the mission reference;
4. **hand-back**: at mission end, on Ctrl-C, on an error or on a stale input the commands
   stop and the vehicle is switched to Hold (or Land); the outcome says which and why. If the
   vehicle does not confirm, its own offboard-loss failsafe (COM_OF_LOSS_T) takes over: the
   rotors are never left on the last command.

On the estimate (:mod:`~quadpayload.bridge.flight.state_estimate`) the tick is ATTITUDE's,
the law's time the instant its command applies, OFFBOARD waits for convergence, and a crossed
health bound ends the flight with reason "estimator".

A PARAM_VALUE that changes a physics parameter starts a re-synthesis in a background thread;
its gains are swapped in bumplessly (:meth:`quadpayload.bridge.control.law.TrackingLaw.set_gains`)
and the swap is logged. Gains are cached on disk, keyed by design and airframe hash.
"""

from __future__ import annotations

import concurrent.futures
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.flight import connection as link
from quadpayload.bridge.flight.config import (
    FlightConfig,
    FlightError,
)
from quadpayload.bridge.flight.gains_cache import GainsCache
from quadpayload.bridge.flight.internals_log import (
    EVENTS_FILE,
    INTERNALS_FILE,
    EventLog,
    InternalsLog,
)
from quadpayload.bridge.flight.mission import MissionSpec
from quadpayload.bridge.flight.outcome import FlightOutcome, FlightStop, HoverSample
from quadpayload.bridge.flight.outputs import MotorCommandError, MotorOutput, px4_command_from_model
from quadpayload.bridge.flight.priority import normal_priority
from quadpayload.bridge.flight.resynthesis import LiveResynthesis
from quadpayload.bridge.flight.telemetry import REQUIRED_INPUTS, TelemetryError, TelemetryState
from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import PAYLOAD_POSITION, PHI, THETA

log = logging.getLogger(__name__)

# The loop raises its stops under this name (the rates flight too).
_Stop = FlightStop

_MAV_MODE_FLAG_SAFETY_ARMED = 128
#: On the truth: ATTITUDE without PAYLOAD_STATE for this long (wall clock) refuses the flight,
#: s. The vehicle sends both on every tick when it runs with --truth.
TRUTH_WAIT_S = 3.0


# -------------------------------------------------------------------------------- flight
class Flight(LiveResynthesis):
    """One flight over an open, target-set connection.

    Parameters
    ----------
    conn
        pymavlink connection (:func:`quadpayload.bridge.flight.connection.open_link` +
        ``wait_heartbeat``).
    params
        The vehicle's parameters (:func:`quadpayload.bridge.flight.connection.fetch_params`).
    gains
        DesignResult for the vehicle's airframe.
    mission
        What to fly.
    output
        Motor-command sink (MAVLink or CAN).
    config
        Rates, limits, end action.
    log_dir
        Where ``internals.csv`` and ``events.jsonl`` go (None: no logs).
    cache
        Gains cache for live re-synthesis (None: re-synthesis without a cache).
    say
        Where user-facing lines go (the CLI prints them; default: the logger).
    clock
        Monotonic wall clock, s.
    resynthesize
        Re-synthesize and swap the gains when a physics parameter changes (default).
    executor
        Where re-synthesis runs: by default a thread; :func:`resynthesis_worker` gives a
        separate process, which does not compete with the loop for the GIL.
    estimated
        :class:`~quadpayload.bridge.flight.state_estimate.EstimatedState` to fly on the
        estimate (None: on the truth, PAYLOAD_STATE).
    """

    def __init__(
        self,
        conn: Any,
        params: link.VehicleParams,
        gains: Any,
        mission: MissionSpec,
        output: MotorOutput,
        config: FlightConfig,
        log_dir: str | Path | None = None,
        cache: GainsCache | None = None,
        say: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        resynthesize: bool = True,
        executor: concurrent.futures.Executor | None = None,
        commander: Any = None,
        estimated: Any = None,
    ) -> None:
        from quadpayload.bridge.control.flight_designs import make_flight_law
        from quadpayload.bridge.control.law import LawConfig
        from quadpayload.sim.plant.model import Plant, hover

        self.conn = conn
        #: Mode and arming: the MAVLink functions of :mod:`.connection` by default, or an
        #: object with its ``set_mode`` and ``arm`` (e.g. ``dds_transport.DdsCommander``).
        self.commander = commander if commander is not None else link
        self.params = params
        self.airframe = params.airframe()
        if gains.airframe_hash != self.airframe.params_hash():
            raise FlightError("the gains were synthesized for another airframe; re-synthesize")
        self.gains = gains
        self.mission = mission
        self.output = output
        self.config = config
        self.cache = cache or GainsCache(synthesize=None)
        self.say = say or log.warning
        self.clock = clock
        self.resynthesize = resynthesize
        self.plant = Plant.from_airframe(self.airframe)
        self.hover_rad_s = hover(self.plant).u0
        self.hover_px4 = px4_command_from_model(self.hover_rad_s, self.airframe)
        #: The plant the hover command and the mission's feed-forward are made for: the
        #: airframe's, or on the estimate the payload the estimator has learned.
        self.trim_plant = self.plant
        self.law = make_flight_law(
            gains,
            LawConfig(omega_max_rad_s=self.airframe.omega_max_rad_s),
            self.airframe,
            prefilter=config.prefilter,
        )
        self.telemetry = TelemetryState(max_age_s=config.max_age_s,
                                        system_id=conn.target_system)  # fmt: skip
        self.internals: InternalsLog | None = None
        self.events: EventLog | None = None
        if log_dir is not None:
            self.internals = InternalsLog(Path(log_dir) / INTERNALS_FILE)
            self.events = EventLog(Path(log_dir) / EVENTS_FILE)
        self.phase = "idle"
        self.steps = 0
        self.gain_version = 0
        self.latency_s: list[float] = []
        self.vehicle_t_s: float | None = None
        self.mode = ""
        self.armed = False
        self._t0: float | None = None
        self._ref: Any = None
        self._start_m: np.ndarray | None = None
        self._duration_s = 0.0
        self._pre_start_t: float | None = None
        self._last_heartbeat_sent = -math.inf
        self._last_cmd_px4 = self.hover_px4
        self._last_send_s = -math.inf
        self._own_executor = executor is None
        self._executor = executor or concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="resynth", initializer=normal_priority
        )
        self._pending: concurrent.futures.Future | None = None
        self._pending_started = 0.0
        self._stop: _Stop | None = None
        self.estimated = estimated
        self._tick_message = "PAYLOAD_STATE" if estimated is None else "ATTITUDE"
        # On the estimate a truth the vehicle may also send (PAYLOAD_STATE, sim --truth) is
        # only logged: its age is no reason to stop; the estimator judges its own inputs.
        self._required = REQUIRED_INPUTS if estimated is None else ("ATTITUDE",)
        self._attitude_since: float | None = None
        self._warm_up()

    def _warm_up(self) -> None:
        """Run the mission and law code once, off the clock: the first real step must not pay
        for imports and JIT compilation (it would arrive hundreds of ms late)."""
        from quadpayload.bridge.control.flight_designs import make_flight_law
        from quadpayload.bridge.control.law import LawConfig
        from quadpayload.sim.plant.model import hover

        h = hover(self.plant, (0.0, 0.0, 1.0))
        ref, duration = self.mission.build(self.plant, h.x0[PAYLOAD_POSITION])
        law = make_flight_law(
            self.gains,
            LawConfig(omega_max_rad_s=self.airframe.omega_max_rad_s),
            self.airframe,
            prefilter=self.config.prefilter,
        )
        law.engage(0.0, h.x0, HoverSample(h.x0, h.u0), h.u0)
        for t in (0.0, 0.5 * duration, duration):
            px4_command_from_model(law.update(t, h.x0, ref.sample(t)), self.airframe)

    # -- events -------------------------------------------------------------------------
    def _event(self, event: str, **fields: Any) -> None:
        t = self.mission_time_s if self._t0 is not None else (self.vehicle_t_s or 0.0)
        if self.events is not None:
            self.events.write(t, event, wall_time_s=time.time(), **fields)
        log.info("%s %s", event, fields)

    @property
    def mission_time_s(self) -> float:
        if self._t0 is None or self.vehicle_t_s is None:
            return 0.0
        return self.vehicle_t_s - self._t0

    # -- message handling ---------------------------------------------------------------
    def handle(self, msg: Any) -> None:
        """Take one received message: telemetry, heartbeat, parameters, timesync; step."""
        now = self.clock()
        kind = msg.get_type()
        if kind == "BAD_DATA" or msg.get_srcSystem() != self.conn.target_system:
            return
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() == self.conn.target_component:
                self.mode = link.mode_name(msg)
                self.armed = bool(msg.base_mode & _MAV_MODE_FLAG_SAFETY_ARMED)
                if self.phase == "engaged" and self.mode != "offboard":
                    self._stop = _Stop(
                        "vehicle left OFFBOARD",
                        f"the vehicle left OFFBOARD (now {self.mode.upper()})",
                    )
            return
        if kind == "TIMESYNC":
            link.answer_timesync(self.conn, msg)
            return
        if kind == "PARAM_VALUE":
            self._on_param(msg)
            return
        if self.estimated is not None:
            self.estimated.on_message(msg)
            if kind == self._tick_message:  # a repeated sample still closes a tick
                self.telemetry.update(msg, now)
                self.vehicle_t_s = self.estimated.advance(now, msg)
                return self._on_tick(now)
        if not self.telemetry.update(msg, now):
            return
        if kind == self._tick_message:
            self.vehicle_t_s = msg.time_usec * 1e-6
            self._on_tick(now)

    def _on_tick(self, arrived: float) -> None:
        if self.phase == "prestream":
            if self._pre_start_t is None:
                self._pre_start_t = self.vehicle_t_s
            self._send(self.hover_px4)
        elif self.phase == "offboard":
            self._send(self.hover_px4)
        elif self.phase == "engage":
            self._engage()
            self._control_step(arrived)
        elif self.phase == "engaged":
            self._control_step(arrived)

    def _send(self, u_px4: np.ndarray) -> None:
        self.output.send(u_px4)
        self._last_cmd_px4 = u_px4
        self._last_send_s = self.clock()
        if (
            self.estimated is not None
            and self.commands_rotor_speeds
            and self.phase in ("offboard", "engage", "engaged")
        ):
            self.estimated.command_sent(self.vehicle_t_s, u_px4)  # applied (not in Hold)

    #: The commands are rotor speeds the estimator may predict with (the rates flight's are
    #: not: its estimator predicts with the ESCs' measured speeds).
    commands_rotor_speeds = True
    #: What the engagement line calls the design ("design", "rates design").
    design_label = "design"

    def _state(self) -> np.ndarray:
        """The state the law gets: the truth, or the estimate where the command applies."""
        if self.estimated is None:
            return self.telemetry.state(self.clock())
        reason = self.estimated.health()
        if reason is not None:
            raise _Stop("estimator", f"estimator: {reason}")
        return self.estimated.state(self.vehicle_t_s)

    def _engage(self) -> None:
        """Bumpless take-over at the current state: the mission starts where the payload is."""
        from quadpayload.sim.plant.model import hover

        x = self._state()
        start = x[PAYLOAD_POSITION]
        self._ref, self._duration_s = self.mission.build(self.trim_plant, start)
        self._start_m = start
        self._t0 = self.vehicle_t_s
        self._engage_law(x, hover(self.trim_plant, tuple(float(v) for v in start)))
        self.phase = "engaged"
        self._event("engaged", start_m=start, mission=self.mission.kind,
                    duration_s=self._duration_s, design=self.gains.design,
                    airframe_hash=self.gains.airframe_hash, vehicle_t0_s=self._t0,
                    state_source="truth" if self.estimated is None else "estimate",
                    **self._engaged_fields())  # fmt: skip
        self.say(f"engaged: flying the {self.mission.kind} mission ({self._duration_s:g} s) "
                 f"with the {self.gains.design} {self.design_label}")  # fmt: skip

    def _trim_on_estimate(self) -> None:
        """Hover and feed-forward for the payload mass and cable length the estimator has
        learned: the law's integrators then need not carry the trim of a payload other than
        the airframe file's (a 1.5x payload took them 6 s to take up), and the vehicle gets
        that hover from OFFBOARD on, so the take-over at it stays bumpless."""
        from quadpayload.sim.plant.model import Plant

        airframe, learned = self.estimated.learned_airframe(self.airframe)
        self.trim_plant = Plant.from_airframe(airframe)
        # Here, not at the take-over: a star's table for the new plant takes tens of ms to
        # build, which the first control step must not wait for.
        self.mission.build(self.trim_plant, np.zeros(3))
        self.hover_px4 = self._hover_command(self.trim_plant)
        self._event("trim", hover_u=self.hover_px4, **learned)

    def _hover_command(self, plant: Any) -> np.ndarray:
        """The command (PX4 order, normalized) that hovers ``plant``."""
        from quadpayload.sim.plant.model import hover

        return px4_command_from_model(hover(plant).u0, self.airframe)

    def _engage_law(self, x: np.ndarray, h: Any) -> None:
        """Engage the law at state ``x``, holding hover ``h`` (model.hover at the start), from
        the command being applied."""
        from quadpayload.bridge.flight.outputs import model_speeds_from_px4

        omega_now = model_speeds_from_px4(self._last_cmd_px4, self.airframe)
        self.law.engage(0.0, x, HoverSample(h.x0, h.u0), omega_now)

    def _engaged_fields(self) -> dict[str, Any]:
        """Extra fields of the "engaged" event."""
        return {}

    def _law_step(self, t_m: float, x: np.ndarray, sample: Any) -> tuple:
        """One law update: (command to send, command to log, ebar, du, saturated)."""
        omega = self.law.update(t_m, x, sample)
        law = self.law
        return (px4_command_from_model(omega, self.airframe), omega, law.last_ebar,
                law.last_du, law.saturated)  # fmt: skip

    def _control_step(self, arrived: float) -> None:
        try:
            x = self._state()
        except TelemetryError as exc:
            raise _Stop("stale telemetry", str(exc)) from None
        t_m = self.mission_time_s
        sample = self._ref.sample(t_m)
        self._check_envelope(t_m, x, sample.x_d)
        cmd, logged, ebar, du, saturated = self._law_step(t_m, x, sample)
        self._send(cmd)
        latency = self.clock() - arrived
        self.latency_s.append(latency)
        self.steps += 1
        if self.internals is not None:
            self.internals.write(t_m, x, sample.x_d, ebar, logged, latency, self.gain_version,
                                 du, saturated)  # fmt: skip
        if self.estimated is not None:
            self.estimated.write_log(t_m)
        self._check_arrival(t_m, x, sample.x_d)

    def _check_arrival(self, t_m: float, x: np.ndarray, x_d: np.ndarray) -> None:
        """At the mission's end: "mission complete" within the arrival tolerance, else "off
        target"."""
        if t_m < self._duration_s:
            return
        error = float(np.linalg.norm(x[PAYLOAD_POSITION] - x_d[PAYLOAD_POSITION]))
        if error > self.config.arrival_tolerance_m:
            raise _Stop("off target", f"mission ended after {t_m:.2f} s with the payload "
                        f"{error:.2f} m from the reference (arrival tolerance "
                        f"{self.config.arrival_tolerance_m:g} m)")  # fmt: skip
        raise _Stop("mission complete", f"mission complete after {t_m:.2f} s, "
                    f"{100 * error:.1f} cm from the reference")  # fmt: skip

    def _check_envelope(self, t_m: float, x: np.ndarray, x_d: np.ndarray) -> None:
        """End the flight (hand-back) when the vehicle leaves the region the law is made for:
        a diverging flight must never end as "mission complete"."""
        tilt = math.acos(max(-1.0, min(1.0, math.cos(x[PHI]) * math.cos(x[THETA]))))
        error = float(np.linalg.norm(x[PAYLOAD_POSITION] - x_d[PAYLOAD_POSITION]))
        if tilt > self.config.max_tilt_rad:
            raise _Stop("safety limit", f"tilt {math.degrees(tilt):.0f} deg beyond the "
                        f"{math.degrees(self.config.max_tilt_rad):.0f} deg limit at "
                        f"t = {t_m:.2f} s")  # fmt: skip
        if error > self.config.max_error_m:
            raise _Stop("safety limit", f"payload {error:.2f} m from the reference, beyond the "
                        f"{self.config.max_error_m:g} m limit at t = {t_m:.2f} s")  # fmt: skip

    # -- the loop -----------------------------------------------------------------------
    def _pump(self, until: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Receive and handle messages until ``until()`` holds; bounded by ``timeout_s``."""
        deadline = self.clock() + timeout_s
        while True:
            if self._stop is not None:
                stop, self._stop = self._stop, None
                raise stop
            if until():
                return
            now = self.clock()
            if now > deadline:
                raise FlightError(f"{what}: nothing after {timeout_s:g} s")
            self._housekeeping(now)
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            if msg is not None:
                self.handle(msg)

    def _housekeeping(self, now: float) -> None:
        if now - self._last_heartbeat_sent >= 1.0:
            # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, state ACTIVE
            self.conn.mav.heartbeat_send(18, 8, 0, 0, 4)
            self._last_heartbeat_sent = now
        self._poll_resynthesis()
        if (
            self.phase == "prestream"
            and self._tick_message not in self.telemetry.samples
            and now - self._last_send_s > 0.1
        ):
            # No tick yet: a lockstep vehicle may be waiting for a command before its first
            # tick. Only until the first tick: after it, one command answers each tick, as an
            # extra one would queue up in a lockstep vehicle and delay every later command.
            self._send(self.hover_px4)
        if self.phase in ("engaged", "engage", "prestream", "offboard"):
            # Inputs not received yet are the start timeout's business, not staleness.
            present = tuple(n for n in self._required if n in self.telemetry.samples)
            try:
                self.telemetry.check(now, required=present)
            except TelemetryError as exc:
                raise _Stop("stale telemetry", str(exc)) from None

    def _first_tick(self) -> bool:
        """Whether the first tick message has come; on the truth, refuses the flight (one
        line) when ATTITUDE comes and PAYLOAD_STATE does not: the vehicle runs without
        ``--truth``."""
        if self.telemetry.samples.get(self._tick_message):
            return True
        if self.estimated is None and "ATTITUDE" in self.telemetry.samples:
            now = self.clock()
            if self._attitude_since is None:
                self._attitude_since = now
            elif now - self._attitude_since > TRUTH_WAIT_S:
                raise FlightError(
                    f"no PAYLOAD_STATE from the vehicle in {TRUTH_WAIT_S:g} s of ATTITUDE: "
                    "--state-source truth needs the vehicle's exact state (quadpayload sim "
                    "--truth); fly on the estimate (--state-source estimate, the default)"
                )
        return False

    def _request_offboard(self, attempts: int = 3) -> None:
        """DO_SET_MODE OFFBOARD; on a refusal keep streaming hover for another pre-stream
        period and ask again (a vehicle whose clock ran late may not count the streak yet)."""
        for attempt in range(1, attempts + 1):
            try:
                self._command(self.commander.set_mode, "offboard", armed=True)
                return
            except link.CommandRefusedError as exc:
                if attempt == attempts:
                    raise
                self._event("mode_refused", mode="offboard", attempt=attempt, error=str(exc))
                t_start = self.vehicle_t_s or 0.0
                self._pump(
                    lambda t_start=t_start: (self.vehicle_t_s or 0.0) - t_start
                    >= self.config.pre_stream_s,
                    self.config.start_timeout_s, "streaming hover commands before OFFBOARD",
                )  # fmt: skip

    def _drain(self, max_messages: int = 100_000) -> None:
        """Drop what queued up before the flight (e.g. during the synthesis): old telemetry
        would otherwise look fresh, as its age counts from when it is read."""
        for _ in range(max_messages):
            if self.conn.recv_match(blocking=False) is None:
                return

    def _command(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        fn(self.conn, *args, on_message=self.handle, **kwargs)
        if self._stop is not None:
            stop, self._stop = self._stop, None
            raise stop

    def run(self) -> FlightOutcome:
        """Fly: pre-stream, OFFBOARD, engage, mission, hand-back. Never raises for a stop;
        returns the outcome (a :class:`FlightError` before engagement is raised).

        The start-up's objects (modules, kernels, the estimator: over 100 k) are kept out of
        the cyclic collector's scans while flying (:func:`gc.freeze`), as the vehicle does:
        a full collection over them pauses a step by tens of ms.
        """
        import gc

        gc.collect()
        gc.freeze()
        try:
            return self._run()
        finally:
            gc.unfreeze()

    def _run(self) -> FlightOutcome:
        cfg = self.config
        self._drain()
        try:
            self.phase = "prestream"
            self._pump(self._first_tick, cfg.start_timeout_s, "waiting for telemetry")
            self._pump(
                lambda: self._pre_start_t is not None and self.vehicle_t_s is not None
                and self.vehicle_t_s - self._pre_start_t >= cfg.pre_stream_s,
                cfg.start_timeout_s, "streaming hover commands before OFFBOARD",
            )  # fmt: skip
            if self.estimated is not None:  # hover on until converged: flight refused before
                est, deadline = self.estimated, self.clock() + cfg.start_timeout_s
                self._pump(lambda: est.converged_by(deadline, self.clock()), math.inf, "")
                self._event("estimator_converged", **est.counters())
                self._trim_on_estimate()
            self._event("prestream_done", hover_u=self.hover_px4)
            self.phase = "offboard"
            self._request_offboard()
            self._event("mode", mode="offboard")
            if not self.armed:
                self._command(self.commander.arm, True)
                self._event("armed")
            self.phase = "engage"
            self._pump(lambda: self._stop is not None, math.inf, "flying")
        except _Stop as stop:
            return self._finish(stop.reason, stop.message)
        except KeyboardInterrupt:
            return self._finish("interrupted", "interrupted (Ctrl-C)")
        except (TelemetryError, MotorCommandError) as exc:
            return self._finish("error", str(exc))
        except FlightError as exc:
            if self.phase in ("engaged", "engage"):
                return self._finish("error", str(exc))
            self._finish("error", str(exc))
            raise
        except QuadPayloadError as exc:
            return self._finish("error", str(exc))
        return self._finish("error", "flight loop ended unexpectedly")

    def _finish(self, reason: str, message: str) -> FlightOutcome:
        was = self.phase
        self.phase = "done"
        handed_back = False
        action = self.config.end_action
        if was in ("offboard", "engage", "engaged"):
            try:
                self.commander.set_mode(self.conn, action, armed=True,
                                        on_message=self._handle_quiet,
                                        timeout_s=self.config.mode_timeout_s)  # fmt: skip
                handed_back = True
                tail = f"vehicle switched to {action.upper()}"
            except QuadPayloadError as exc:
                tail = (f"the vehicle did not confirm {action.upper()} ({exc}); its offboard-"
                        "loss failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT) takes over as the "
                        "commands have stopped")  # fmt: skip
        else:
            tail = "the vehicle was never in OFFBOARD"
            handed_back = True
        extra = {} if self.estimated is None else {"estimator": self.estimated.close()}
        self._event("end", reason=reason, message=message, handed_back=handed_back,
                    end_action=action, steps=self.steps, **extra)  # fmt: skip
        self.say(f"{message}; {tail}")
        if self._own_executor:
            self._executor.shutdown(wait=False, cancel_futures=True)
        for f in (self.internals, self.events):
            if f is not None:
                f.close()
        return FlightOutcome(reason, f"{message}; {tail}", handed_back, self.steps,
                             self.gain_version, self.latency_s)  # fmt: skip

    def _handle_quiet(self, msg: Any) -> None:
        """During hand-back: keep telemetry and heartbeats, send no motor commands."""
        if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == self.conn.target_system:
            self.mode = link.mode_name(msg)
