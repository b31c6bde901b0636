"""The simulated vehicle's loop: links -> flight controller -> physics -> telemetry.

:class:`VehicleRuntime` ties together the links (:mod:`quadpayload.sim.vehicle.mavlink_link`),
the parameter server, the flight-controller logic
(:mod:`quadpayload.sim.vehicle.flight_controller`), the physics behind one seam (:class:`Physics`,
around :class:`quadpayload.sim.plant.hybrid.HybridIntegrator`) and the telemetry streams, and
runs them on a real-time or a lockstep clock (:mod:`quadpayload.sim.vehicle.clock`). On a
fresh install the ``sim`` command builds the physics in a thread meanwhile (its kernels
compile), the vehicle answering as a booting PX4 (:mod:`quadpayload.sim.vehicle.services.boot`).

Real time: the physics runs at 1 kHz paced by the wall clock; input is served while waiting
for the next tick; the onboard Hold/Land controller runs every ``HOLD_DIVIDER`` ticks.

Lockstep: the telemetry of step k (all streams due at its vehicle time, PAYLOAD_STATE last)
is sent, then the vehicle waits for motor command k (SET_ACTUATOR_CONTROL_TARGET or
HIL_ACTUATOR_CONTROLS on any link, whether applied or not), then advances the physics by one
control period. Everything depends only on the messages received, so two runs of the same
command sequence give identical telemetry.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.firmware_params import (
    DEFAULT_PARAMS_PATH,
    Airframe,
    ParamFile,
    ParamSet,
    QuadPayloadError,
    read_params,
)
from quadpayload.sim.plant.model import Plant, hover
from quadpayload.sim.vehicle import streams
from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.vehicle.clock import LockstepClock, RealTimeClock, latency_summary
from quadpayload.sim.vehicle.flight_controller import (
    Event,
    Mode,
    Spawn,
)
from quadpayload.sim.vehicle.hold import HoldGain, design_hold_gain
from quadpayload.sim.vehicle.mavlink_link import (
    Channel,
    Link,
    LinkSet,
    open_link,
    parse_link_url,
)
from quadpayload.sim.vehicle.offboard_rates import RatesFlightController
from quadpayload.sim.vehicle.param_server import ParamServer, apply_px4_dump
from quadpayload.sim.vehicle.physics import Physics, warm_up_kernels
from quadpayload.sim.vehicle.rate_control import ATTITUDE_IGNORE
from quadpayload.sim.vehicle.sensing import Sensing, served_params
from quadpayload.sim.vehicle.services.boot import serve_until_ready
from quadpayload.sim.vehicle.services.commands import CommandService
from quadpayload.sim.vehicle.services.ftp import FtpService
from quadpayload.sim.vehicle.services.params import ParamService
from quadpayload.sim.vehicle.services.statustext import statustext_messages
from quadpayload.sim.vehicle.services.timesync import TimesyncService
from quadpayload.sim.wire.dialect import mavlink as mav
from quadpayload.sim.wire.signing import Signing
from quadpayload.sim.wire.tlog import TlogWriter

log = logging.getLogger(__name__)

#: Marks a CAN motor command in the input queue (its controls take the channel's place).
_CAN = object()
_DDS = object()  # ... and a DDS sample

#: The onboard (companion) link and the GCS link PX4 SITL opens.
DEFAULT_LINKS: tuple[str, ...] = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550?mode=normal")
#: Physics ticks per onboard Hold/Land controller update (250 Hz at 1 kHz physics).
HOLD_DIVIDER = 4
#: After a stall, real time runs up to this many overdue physics ticks as one batch (one
#: input pass and one telemetry pass, not one per tick): 10 ms, so offboard loss is still
#: noticed within 10 ms of its deadline.
CATCH_UP_MAX_TICKS = 10
#: esc.Status period on the CAN bus, s (vehicle time).
ESC_STATUS_PERIOD_S = 0.02
#: Messages that carry motor commands (lockstep advances one period per message).
MOTOR_MESSAGES = ("SET_ACTUATOR_CONTROL_TARGET", "HIL_ACTUATOR_CONTROLS")
#: Messages that carry body-rate setpoints for PX4's rate loop (lockstep: one period each).
RATE_MESSAGES = ("SET_ATTITUDE_TARGET",)
#: The vehicle's MAVLink services (one module each in :mod:`quadpayload.sim.vehicle.services`).
SERVICES = (ParamService, CommandService, TimesyncService, FtpService)
#: Every message a service handles.
SERVICE_MESSAGES: tuple[str, ...] = tuple(m for service in SERVICES for m in service.MESSAGES)


@dataclass(frozen=True)
class VehicleConfig:
    """Everything ``quadpayload sim`` can set.

    Attributes
    ----------
    params_path
        ``.params`` file (the shipped airframe if None).
    links
        Link URLs (see :mod:`quadpayload.sim.vehicle.mavlink_link`).
    lockstep
        Lockstep clock instead of real time.
    lockstep_period_s
        Vehicle time advanced per motor command in lockstep, s.
    signing_key
        32-byte MAVLink 2 signing key, or None.
    tlog_path
        Write every packet both ways to this ``.tlog``.
    write_back
        Write accepted PARAM_SETs back to ``params_path`` atomically.
    spawn
        Start condition.
    imu_noise_std
        (accel m/s^2, gyro rad/s): sets SIM_ACC_NOISE and SIM_GYR_NOISE, or None.
    seed
        Seed of every sensor model's noise (one stream each: lockstep runs repeat).
    realism, truth, true_params_path
        ``--realism`` (a preset replacing every ``SIM_*`` value; None keeps the file's),
        ``--truth`` (PAYLOAD_STATE on the links too), ``--true-params`` (the airframe that
        flies, if not ``params_path``'s): see :class:`quadpayload.sim.vehicle.sensing.Sensing`.
    dt_s
        Physics step, s.
    duration_s
        Stop after this much vehicle time (None: run until stopped).
    can_interface, can_channel, can_node_id
        Take motor commands from a CAN bus too (python-can interface and channel, DroneCAN
        node id of the ESC side), see :class:`quadpayload.sim.vehicle.can_esc.EscBus`.
    px4_params_path, dds, dds_domain, dds_release, dds_namespace
        A PX4 parameter dump to serve; PX4's uXRCE-DDS interface too (docs/dds.md).
    """

    params_path: Path | None = None
    links: tuple[str, ...] = DEFAULT_LINKS
    lockstep: bool = False
    lockstep_period_s: float = 0.004
    signing_key: bytes | None = None
    tlog_path: Path | None = None
    write_back: bool = False
    spawn: Spawn = field(default_factory=Spawn)
    imu_noise_std: tuple[float, float] | None = None
    seed: int = 0
    realism: str | None = None
    truth: bool = False
    true_params_path: Path | None = None
    dt_s: float = 1e-3
    duration_s: float | None = None
    can_interface: str | None = None
    can_channel: str | None = None
    can_node_id: int = 20
    px4_params_path: Path | None = None
    dds: bool = False
    dds_domain: int = 0
    dds_release: str = "1.15"
    dds_namespace: str = ""


def _freeze_start_up() -> None:
    """Collect the start-up's garbage, then move what is left (modules, compiled kernels,
    the models: ~120 k objects) out of the cyclic collector's sight (:func:`gc.freeze`).

    The loop allocates little that outlives a tick, but now and then its collections reach
    the oldest generation, and a full collection over the start-up's objects took 5 ms
    (generation 1) to 140 ms (generation 2) here: tens of ticks late at 1 kHz, whenever one
    fell in a run. Frozen, they are not scanned; the loop's own garbage is collected as before.
    """
    gc.collect()
    gc.freeze()


class VehicleRuntime:
    """The simulated PX4-like vehicle (see the module docstring).

    Raises
    ------
    QuadPayloadError
        From construction, for a broken ``.params`` file, a bad link URL, a port in use.
    """

    def __init__(
        self, config: VehicleConfig = VehicleConfig(), *, physics_in_background: bool = False
    ) -> None:
        """Read the parameters, open the links; build the physics (compiling its kernels on
        a fresh install), here or, with ``physics_in_background``, in a thread while
        :meth:`run` already answers as a booting PX4 (:mod:`.services.boot`)."""
        self.config = config
        path = config.params_path or DEFAULT_PARAMS_PATH
        pfile: ParamFile = read_params(path)
        served = (
            None
            if config.px4_params_path is None
            else apply_px4_dump(pfile, config.px4_params_path)
        )  # a stock PX4's set served; what the simulator uses of it applies
        params = served_params(pfile.params, config.realism, config.imu_noise_std)
        pfile = dataclasses.replace(pfile, params=params)
        self.sys_id = int(params["MAV_SYS_ID"])
        self.comp_id = int(params["MAV_COMP_ID"])
        # The autopilot's knowledge (served, the onboard controller's model) and the airframe
        # that flies (--true-params, and the rotors' coefficient error).
        self.airframe = Airframe.from_params(params)
        self.tlog = TlogWriter(config.tlog_path) if config.tlog_path else None
        self.sensing = Sensing(params, config, self.tlog, self.sys_id, self.comp_id)
        self.params = ParamServer(
            pfile,
            path if config.write_back else None,
            validate=self._validate_params,
            on_change=self._params_changed,
            served=served,
        )
        self.origin = _origin(pfile.params)
        signing = None
        self.links = LinkSet()
        try:
            for i, url in enumerate(config.links):
                spec = parse_link_url(url)
                if config.signing_key is not None:
                    signing = Signing(config.signing_key, link_id=i)
                self.links.links.append(
                    open_link(spec, self.sys_id, self.comp_id, signing=signing, tlog=self.tlog)
                )
        except QuadPayloadError:
            self.links.close()
            raise
        every_tick = ("ATTITUDE", "PAYLOAD_STATE") if config.lockstep else ()
        # Without --truth the exact state leaves only into the vehicle's own .tlog.
        disabled = () if config.truth else ("PAYLOAD_STATE",)
        self.schedules: dict[Link, streams.StreamSchedule] = {
            link: streams.StreamSchedule(streams.RATE_TABLES[link.spec.mode], every_tick, disabled)
            for link in self.links.links
        }
        self.can = None
        if config.can_interface:
            self.can = _open_can(config)
        self.dds = None  # opened with the physics: its endpoint drives the flight controller
        #: Lockstep: wall-clock s from a step's telemetry leaving to its motor command.
        self.reply_latency_s: deque[float] = deque(maxlen=100_000)
        self._emitted_at: float | None = None
        self._tick = 0
        self._status: tuple[tuple, tm.VehicleStatus | None] = ((), None)
        self._px4_index: tuple[Airframe | None, np.ndarray] = (None, np.arange(4))
        self._text_id = 0
        self._next_esc_status_s = 0.0
        self._pending: deque = deque()
        self._unix_start_us = int(time.time() * 1e6)
        self._cpu_mark = (time.process_time(), time.monotonic())
        self._load_permille = 0
        self.rt_clock: RealTimeClock | None = None
        self.counters: dict[str, float] = dict.fromkeys(
            ("motor_messages", "rate_messages", "steps", "unhandled"), 0
        )
        self._stop = threading.Event()
        self._handlers: dict[str, Callable[[Any, Channel], None]] = {}
        for service in SERVICES:
            self._handlers.update(service(self).handlers())
        # The physics: until it is built, gain, physics and fc are None (see run's boot).
        self.gain: HoldGain | None = None
        self.physics: Physics | None = None
        self.fc: RatesFlightController | None = None
        self._boot_events: list[Event] = []
        self.ready = threading.Event()  # set once the physics is built, kernels loaded
        self.physics_ready_s: float | None = None  # s from construction to ready
        self._physics_error: BaseException | None = None
        self._t_created = time.monotonic()
        if physics_in_background:
            threading.Thread(target=self._build_physics_in_thread, name="vehicle-physics",
                             daemon=True).start()  # fmt: skip
        else:
            self._build_physics()

    def _build_physics(self) -> None:
        """The plant, the hold gain, the integrator and the flight controller; the kernels'
        warm-up; the DDS endpoint (it drives the flight controller). Published (and
        :attr:`ready` set) only when all is done."""
        config, params = self.config, self.params.params
        gain = design_hold_gain(Plant.from_airframe(self.airframe))
        plant = self.sensing.physics_plant(params)
        physics = Physics(plant, config.spawn, config.dt_s, self.sensing.realism.motor_tau_s)
        x0 = physics.x.copy()
        fc = RatesFlightController(
            gain,
            self.airframe.omega_max_rad_s,
            self.airframe.model_order,
            params,
            x0,
            config.spawn,
        )
        warm_up_kernels(plant, x0, config.dt_s, HOLD_DIVIDER)
        # PX4's rate loop (OFFBOARD rates mode): a scratch loop through one sample.
        af = self.airframe
        scratch = RatesFlightController(gain, af.omega_max_rad_s, af.model_order, params, x0.copy())
        scratch.rate_setpoint(ATTITUDE_IGNORE, (0.0, 0.0, 0.0), 0.5, 0.0)
        scratch.rate_loop_step(0.0, x0, np.zeros(3))
        self._rotor_cmd = fc.rotor_command(physics.x, config.dt_s * HOLD_DIVIDER, physics.contact())
        self.gain, self.physics, self.fc = gain, physics, fc
        if config.dds:  # cyclonedds is imported only by a vehicle that speaks DDS
            from quadpayload.sim.vehicle.dds_endpoint import open_dds_endpoint

            self.dds = open_dds_endpoint(self, CommandService(self), self._motor_command)
        self.physics_ready_s = time.monotonic() - self._t_created
        self.ready.set()

    def _build_physics_in_thread(self) -> None:
        try:
            self._build_physics()
        except BaseException as exc:  # handed to run(), which raises it in its own thread
            self._physics_error = exc

    # ------------------------------------------------------------------ parameters
    def _validate_params(self, candidate: ParamSet) -> None:
        af = Airframe.from_params(candidate)
        plant = Plant.from_airframe(af)
        hover(plant)
        design_hold_gain(plant)
        hover(self.sensing.physics_plant(candidate))

    def _params_changed(self, params: ParamSet, name: str) -> None:
        self.fc.params = params
        if name.startswith(("QP_", "CA_")):
            self.airframe = Airframe.from_params(params)
            self.gain = design_hold_gain(Plant.from_airframe(self.airframe))
            true_airframe = self.sensing.true_params is not None
            if not true_airframe:
                self.physics.set_plant(self.sensing.physics_plant(params))
            self.fc.set_gain(self.gain, self.airframe.omega_max_rad_s, self.physics.x)
            what = "autopilot's model updated" if true_airframe else "physics updated"
            self.say(mav.MAV_SEVERITY_INFO, f"{name} changed: {what}")
        elif name.startswith("SIM_"):
            self.sensing.params_changed(params, name, self.physics)
        elif name.startswith("SIH_LOC"):
            self.origin = _origin(params)
        elif name in ("MAV_SYS_ID", "MAV_COMP_ID"):
            self.say(mav.MAV_SEVERITY_INFO, f"{name} takes effect after a restart")

    # ------------------------------------------------------------------ time
    @property
    def now_s(self) -> float:
        return self._tick * self.config.dt_s

    # ------------------------------------------------------------------ run
    def stop(self) -> None:
        """Ask the loop to end (thread-safe)."""
        self._stop.set()

    def run(self, stop: threading.Event | None = None) -> dict[str, Any]:
        """Run until stopped or ``duration_s``; return :meth:`stats`. Closes the links."""
        if stop is not None:
            self._stop = stop
        cpu0, wall0 = time.process_time(), time.monotonic()
        try:
            if not self.ready.is_set():
                serve_until_ready(self)  # a booting PX4 meanwhile (services/boot.py)
            if self._stop.is_set():
                pass
            else:
                _freeze_start_up()
                if self.config.lockstep:
                    self._run_lockstep()
                else:
                    self._run_realtime()
        finally:
            gc.unfreeze()  # what start-up left is the collector's again (a test's process)
            self.close()
            self.counters["run_cpu_s"] = time.process_time() - cpu0
            self.counters["run_wall_s"] = time.monotonic() - wall0
            self.counters["run_start_monotonic_s"] = wall0
        return self.stats()

    def close(self) -> None:
        if getattr(self, "dds", None) is not None:
            self.dds.close()
        self.links.close()
        if self.tlog is not None:
            self.tlog.close()
        if self.can is not None:
            self.can.close()

    def _run_realtime(self) -> None:
        self._emit_telemetry()  # before the clock starts: the first batch is the largest
        self.links.flush()
        clock = RealTimeClock(self.config.dt_s)
        self.rt_clock = clock
        while not self._stop.is_set():
            if self.config.duration_s is not None and self.now_s >= self.config.duration_s:
                break
            n = clock.wait_for_tick(self.links.wait, self._service, CATCH_UP_MAX_TICKS)
            self._service()
            self._advance(n)
            self._emit_telemetry()
            self.links.flush()

    def _run_lockstep(self) -> None:
        clock = LockstepClock(self.config.dt_s, self.config.lockstep_period_s)
        self._emit_telemetry()
        self.links.flush()
        last_keepalive = time.monotonic()
        emitted_at = None  # the first step waits for the client to start: not a reply time
        while not self._stop.is_set():
            if self.config.duration_s is not None and self.now_s >= self.config.duration_s - 1e-12:
                break
            if not self._pending:
                # Usually the command is not there yet: sleep until it is (select returns
                # at once if it is), then read it.
                self._wait_for_input(0.2)
            got = self._service(until_motor=True)
            if not got:
                if time.monotonic() - last_keepalive > 1.0:
                    # Paused on the client: keep clients' link timeouts from firing.
                    last_keepalive = time.monotonic()
                    self._broadcast(tm.heartbeat(self.snapshot(with_accel=False)))
                    self.links.flush()
                continue
            if emitted_at is not None:
                self.reply_latency_s.append(time.perf_counter() - emitted_at)
            self._advance(clock.steps_per_period)
            self._emit_telemetry()
            self.links.flush()
            emitted_at = time.perf_counter()

    def _wait_for_input(self, timeout_s: float) -> None:
        """Sleep until a MAVLink link or the CAN bus has input, or ``timeout_s`` passes.

        A CAN bus without a descriptor (python-can's virtual bus) cannot be waited on, so
        the wait is cut to 1 ms and the caller polls again.
        """
        extra = (self.dds.fileno(),) if self.dds is not None else ()
        if self.can is None:
            self.links.wait(timeout_s, extra_fds=extra)
            return
        fd = self.can.fileno()
        if fd is None:
            self.links.wait(min(timeout_s, 1e-3), extra_fds=extra)
        else:
            self.links.wait(timeout_s, extra_fds=(fd, *extra))

    # ------------------------------------------------------------------ physics
    def _advance(self, n_ticks: int) -> None:
        """Advance the physics ``n_ticks`` steps (1 in real time, or the ticks overdue after a
        stall; a period in lockstep).

        Rotor commands are held over chunks: one tick (the hold controller updating every
        ``HOLD_DIVIDER`` ticks) when ``n_ticks`` is 1, all of them under OFFBOARD (the
        command is constant over them), ``HOLD_DIVIDER`` ticks otherwise.
        """
        dt = self.config.dt_s
        done = 0
        while done < n_ticks:
            fc = self.fc
            if n_ticks == 1:
                m = 1
            elif fc.mode is Mode.OFFBOARD or not fc.armed or fc.terminated:
                m = n_ticks - done
            else:
                m = min(HOLD_DIVIDER, n_ticks - done)
            x = self.physics.x
            fc.update(self.now_s, x)
            if fc.rates_active:  # PX4's rate loop: chunks end at its gyro samples
                m, cmd = fc.rates_chunk(self.now_s, dt, m, x, self.physics.accelerations)
                self._rotor_cmd = self._rotor_cmd if cmd is None else cmd
            elif m > 1 or self._tick % HOLD_DIVIDER == 0 or fc.mode is Mode.OFFBOARD:
                # OFFBOARD drives the rotors from the command alone: no contact state needed.
                contact = None if fc.mode is Mode.OFFBOARD else self.physics.contact()
                self._rotor_cmd = fc.rotor_command(x, dt * (m if m > 1 else HOLD_DIVIDER), contact)
            elif not fc.armed or fc.terminated:
                self._rotor_cmd = np.zeros(4)
            self.sensing.air_forces(self.physics, m * dt)
            cmd = self.sensing.actuated(
                self._rotor_cmd, self.airframe.omega_max_rad_s, self.physics.plant.omega_max_rad_s
            )
            self.physics.step(cmd, m)
            self._tick += m
            done += m
            landed = self.physics.landed
            if landed and not fc.on_ground:
                fc.touch_down(self.now_s)
            elif not landed and fc.on_ground:
                fc.lift_off()
        self.counters["steps"] += 1
        if self.can is not None and self.now_s + 1e-9 >= self._next_esc_status_s:
            self._next_esc_status_s = self.now_s + ESC_STATUS_PERIOD_S
            self.can.publish_status(self.sensing.measured_omega_px4(self._omega_px4()))
        self.flush_events()

    def _omega_px4(self) -> np.ndarray:
        # PX4 motor i is model rotor argsort(model_order)[i].
        af = self.physics.plant.airframe
        if self._px4_index[0] is not af:
            self._px4_index = (af, np.argsort(af.model_order))
        return self.physics.omega[self._px4_index[1]]

    # ------------------------------------------------------------------ telemetry
    def truth_snapshot(self, with_accel: bool = True) -> tm.Snapshot:
        """The exact physics instant (what the sensor models sample; PAYLOAD_STATE)."""
        pa = self.physics.plant.airframe
        fc = self.fc
        key = (
            fc.armed,
            fc.custom_mode,
            fc.system_status,
            fc.landed_state,
            self.links.errors + (self.can.errors if self.can is not None else 0),
            0 if self.config.lockstep else self._load_permille,
        )
        if self._status[0] != key:  # it rarely changes: build it only when it does
            self._status = (key, tm.VehicleStatus(*key[:5], load_permille=key[5]))
        status = self._status[1]
        return tm.Snapshot(
            time_s=self.now_s,
            x=self.physics.x.copy(),
            qdd=self.physics.accelerations() if with_accel else np.zeros(8),
            u_px4=self._omega_px4() / pa.omega_max_rad_s,
            # Slack: the quad is the actual distance from the payload along the best-effort
            # cable direction, so the quad's telemetry positions stay exact.
            cable_length_m=self.physics.cable_distance_m,
            payload_mass_kg=pa.payload_mass_kg,
            gravity_m_s2=pa.gravity_m_s2,
            origin=self.origin,
            ext_force_n=self.physics.integrator.ext_force_n.copy(),
            unix_time_us=0 if self.config.lockstep else self._unix_start_us + self.now_s_us,
            status=status,
        )

    def snapshot(self, with_accel: bool = True) -> tm.Snapshot:
        """What the vehicle reports now: the truth snapshot with the estimate and the ESC
        reading the messages carry (see :class:`quadpayload.sim.vehicle.telemetry.Snapshot`)."""
        return self.sensing.reported(self.truth_snapshot(with_accel), self.now_s)

    @property
    def now_s_us(self) -> int:
        return int(round(self.now_s * 1e6))

    def _emit_telemetry(self) -> None:
        """Sample the sensor models that are due, send the encoder readings that became
        visible, log the truth, and send the streams that are due (PAYLOAD_STATE last)."""
        now = self.now_s
        due = {link: sched.due(now) for link, sched in self.schedules.items()}
        streams = any(due.values())
        truth = self.sensing.sample(now, streams, self.truth_snapshot, self._omega_px4,
                                    self.links.links)  # fmt: skip
        if self.dds is not None:  # after the models' samples (and CABLE_SENSOR), as MAVLink's
            self.dds.publish_due(now, self.snapshot, self.airframe.omega_max_rad_s)
        if truth is None or not streams:
            return
        if self._tick % 1000 == 0:
            self._update_load()
        snap = self.sensing.reported(truth, now)
        built: dict[str, mav.MAVLink_message | None] = {}
        for link, names in due.items():
            for name in names:
                msg = built.get(name, _UNBUILT)
                if msg is _UNBUILT:
                    msg = built[name] = tm.BUILDERS[name](snap)
                if msg is not None:  # None: nothing to report yet (an estimate still late)
                    link.broadcast(msg)

    def _update_load(self) -> None:
        cpu, wall = time.process_time(), time.monotonic()
        c0, w0 = self._cpu_mark
        if wall > w0:
            self._load_permille = int(min(1000, 1000 * (cpu - c0) / (wall - w0)))
        self._cpu_mark = (cpu, wall)

    def say(self, severity: int, text: str) -> None:
        events = self._boot_events if self.fc is None else self.fc.events
        events.append(Event(severity, text))

    def flush_events(self) -> None:
        if self._boot_events:
            events, self._boot_events = self._boot_events, []
        elif self.fc is None or not self.fc.events:
            return
        else:
            events = []
        if self.fc is not None:
            events += self.fc.drain_events()
        for ev in events:
            for msg in statustext_messages(ev.severity, ev.text, self._next_text_id()):
                self._broadcast(msg)

    def _next_text_id(self) -> int:
        self._text_id = self._text_id % 65535 + 1
        return self._text_id

    def _broadcast(self, msg: mav.MAVLink_message) -> None:
        self.links.broadcast(msg)

    # ------------------------------------------------------------------ input
    def _service(self, until_motor: bool = False) -> bool:
        """Handle waiting input. With ``until_motor``, stop after the first motor command
        (the rest waits for the next lockstep step) and say whether one came."""
        if not self._pending:
            self._pending.extend(self.links.poll())
            if self.can is not None:
                self._pending.extend((_CAN, u) for u in self.can.poll())
            if self.dds is not None:
                self._pending.extend((_DDS, s) for s in self.dds.poll())
        got = False
        while self._pending:
            msg, ch = self._pending.popleft()
            if msg is _CAN:
                is_motor = self._motor_command(list(map(float, ch)), 0, None)
            elif msg is _DDS:
                is_motor = self.dds.handle(ch, self.now_s, self.params.params)
            else:
                is_motor = self._handle(msg, ch)
            self.flush_events()
            if is_motor and until_motor:
                got = True
                break
        self.links.flush()  # replies leave at once
        return got

    def _handle(self, msg: Any, ch: Channel | None) -> bool:
        """Dispatch one MAVLink message; True if it was a motor command."""
        mtype = msg.get_type()
        if mtype in MOTOR_MESSAGES:
            if mtype == "SET_ACTUATOR_CONTROL_TARGET" and not self.for_me(
                msg.target_system, msg.target_component
            ):
                return False
            source = (msg.get_srcSystem(), msg.get_srcComponent()) if ch is not None else None
            return self._motor_command(msg.controls, getattr(msg, "time_usec", 0), source)
        if mtype in RATE_MESSAGES:
            if not self.for_me(msg.target_system, msg.target_component):
                return False
            self.counters["rate_messages"] += 1
            source = (msg.get_srcSystem(), msg.get_srcComponent()) if ch is not None else None
            return self.fc.rate_setpoint_message(msg, self.now_s, source)
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(msg, ch)
        return False

    def _motor_command(self, controls: Any, time_usec: int, source: Any, signal: bool = True):
        """A motor command from MAVLink (``source`` (system, component)), CAN (None) or DDS
        (``"dds"``: not the offboard signal); True unless duplicated or reordered."""
        self.counters["motor_messages"] += 1
        stale_before = self.fc.stale_motor_commands
        applied = self.fc.motor_command(controls, self.now_s, time_usec, source, signal)
        if self.fc.stale_motor_commands != stale_before:
            return False  # a duplicated or reordered packet is not a new command step
        if applied and not self.config.lockstep:
            self._rotor_cmd = self.fc.rotor_command(
                self.physics.x, self.config.dt_s, self.physics.contact()
            )
        return True

    def for_me(self, target_system: int, target_component: int) -> bool:
        """Whether a message addressed to (system, component) is for this vehicle (0: any)."""
        return target_system in (0, self.sys_id) and target_component in (0, self.comp_id)

    # ------------------------------------------------------------------ report
    def stats(self) -> dict[str, Any]:
        fc = self.fc
        out: dict[str, Any] = {
            "vehicle_time_s": self.now_s,
            "mode": fc.mode.name if fc is not None else "BOOT",
            "armed": fc is not None and fc.armed,
            "refused_motor_commands": fc.refused_motor_commands if fc is not None else 0,
            "stale_motor_commands": fc.stale_motor_commands if fc is not None else 0,
            "applied_motor_commands": fc.applied_motor_commands if fc is not None else 0,
            "physics_ready_s": self.physics_ready_s,
            "refused_rate_setpoints": fc.refused_rate_setpoints if fc is not None else 0,
            "stale_rate_setpoints": fc.stale_rate_setpoints if fc is not None else 0,
            "applied_rate_setpoints": fc.applied_rate_setpoints if fc is not None else 0,
            **self.counters,
            "reply_latency_s": latency_summary(self.reply_latency_s),
            "links": {link.spec.url: vars(link.stats).copy() for link in self.links.links},
        }
        if self.rt_clock is not None:
            out["ticks"] = self.rt_clock.stats.as_dict()
        if self.dds is not None:
            out["dds"] = dict(self.dds.counters)
        return out


_UNBUILT = object()


def _origin(params: ParamSet) -> tm.Origin:
    return tm.Origin(
        int(params["SIH_LOC_LAT0"]), int(params["SIH_LOC_LON0"]), float(params["SIH_LOC_H0"])
    )


def _open_can(config: VehicleConfig) -> Any:
    try:
        from quadpayload.sim.vehicle.can_esc import EscBus
    except ImportError as exc:
        raise QuadPayloadError(
            f"the CAN ESC side is not available ({exc}); run without --can-interface"
        ) from None
    return EscBus(
        interface=config.can_interface,
        channel=config.can_channel or "qp0",
        node_id=config.can_node_id,
    )
