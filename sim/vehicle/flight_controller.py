"""The flight-controller logic of the simulated vehicle: arming, modes, failsafe, commands.

No I/O here: :class:`FlightController` takes decoded commands and motor commands with the
vehicle time, and says what the rotors do, what the status messages show and which events a
user should see (STATUSTEXT). The runtime (:mod:`quadpayload.sim.vehicle.runtime`) feeds it from the
links and the physics.

PX4 behaviour kept (DESIGN.md; PX4 wins where they differ):

- custom_mode = main << 16 | sub << 24: HOLD = AUTO (4) / LOITER (3), LAND = AUTO / LAND (6),
  OFFBOARD = 6; flight termination reports MANUAL (1) as PX4 does.
- Disarming in the air is refused unless forced (param2 = 21196).
- OFFBOARD is refused unless motor commands have been arriving at more than 2 Hz for 1 s.
- Offboard loss: after COM_OF_LOSS_T without a valid motor command, the COM_OBL_RC_ACT action
  (4 Land, 5 Hold, 6 Terminate, 7 Disarm); system_status becomes CRITICAL (or
  FLIGHT_TERMINATION) until a mode is commanded again.
- Motor commands are normalized [0, 1] per PX4 motor; one non-finite or out-of-range value
  refuses the whole command (counted, never applied).

Ground operations (the physics is the hybrid slack/taut cable + ground model,
:mod:`quadpayload.sim.plant.hybrid`): the vehicle spawns landed and disarmed (``Spawn("landed")``,
PX4 SITL's start) or hanging in HOLD (``Spawn("hover")``). TAKEOFF (AUTO sub mode 2) climbs on the
quad-only law (:mod:`quadpayload.sim.vehicle.ground_control`) until the payload hangs, then on the
LQR hold to the takeoff altitude, then switches to HOLD. LAND lowers the payload on the LQR until it
rests on the ground, then lands the quad beside it on the quad-only law; the quad's landed detector
ends the landing, COM_DISARM_LAND later it disarms. Arming on the ground without a takeoff disarms
after COM_DISARM_PRFLT.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.model import Plant
from quadpayload.sim.plant.state import PAYLOAD_POSITION, PSI, ZP
from quadpayload.sim.vehicle.ground_control import QuadOnlyController
from quadpayload.sim.vehicle.hold import LAND_SPEED_M_S, HoldController, HoldGain
from quadpayload.sim.wire import px4_modes as px4
from quadpayload.sim.wire.dialect import mavlink as mav

log = logging.getLogger(__name__)

FORCE_DISARM_MAGIC = 21196
#: Motor commands must arrive at more than this rate before OFFBOARD is accepted, Hz.
OFFBOARD_MIN_RATE_HZ = 2.0
#: ... for at least this long, s.
OFFBOARD_MIN_STREAK_S = 1.0
#: A motor-command timestamp this far behind the last one means the sender restarted.
SENDER_RESTART_US = 5_000_000
#: Senders whose last motor-command timestamp is remembered (bounded against floods).
MAX_SOURCES = 16
#: Payload altitude of the ground plane (NWU z), m.
GROUND_ALTITUDE_M = 0.0

#: Climb speed of a takeoff, m/s (within docs/ground.md's lift-off swing bound, <= 0.5).
TAKEOFF_SPEED_M_S = 0.4
#: Descent speed of the quad after the payload is set down, m/s.
LAND_FINAL_SPEED_M_S = 0.25
#: The quad lands this far (horizontally) from the payload it set down, m.
LAND_BESIDE_M = 0.3
#: ... first descending to this height (quad centre), then moving aside, then landing, m.
LAND_ASIDE_HEIGHT_M = 0.3
#: Horizontal error below which the quad finishes the landing, m.
LAND_ASIDE_TOL_M = 0.03
#: The payload must hang (taut cable, off the ground) this long before the LQR takes over, s.
HANDOVER_S = 0.5
#: Takeoff ends (HOLD) when the payload is within this height of its target, m.
TAKEOFF_DONE_M = 0.1


class Mode(enum.Enum):
    """Flight modes the simulated vehicle implements."""

    HOLD = (px4.PX4_MAIN_AUTO, px4.PX4_SUB_AUTO_LOITER)
    TAKEOFF = (px4.PX4_MAIN_AUTO, px4.PX4_SUB_AUTO_TAKEOFF)
    LAND = (px4.PX4_MAIN_AUTO, px4.PX4_SUB_AUTO_LAND)
    OFFBOARD = (px4.PX4_MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)


class OffboardLossAction(enum.IntEnum):
    """COM_OBL_RC_ACT values (PX4 numbering)."""

    LAND = 4
    HOLD = 5
    TERMINATE = 6
    DISARM = 7


def decode_custom_mode(main: int, sub: int) -> Mode | None:
    """The mode for PX4 main/sub mode numbers (OFFBOARD has no sub mode), None if not
    implemented."""
    for mode in Mode:
        m, s = mode.value
        if main == m and (sub == s or mode is Mode.OFFBOARD):
            return mode
    return None


@dataclass(frozen=True)
class Event:
    """Something a user should see: STATUSTEXT severity (MAV_SEVERITY) and text."""

    severity: int
    text: str


SPAWN_KINDS = ("landed", "hover")


@dataclass(frozen=True)
class Spawn:
    """How the vehicle starts.

    Attributes
    ----------
    kind
        ``"landed"``: disarmed on the ground, cable slack, payload resting beside the quad
        (PX4 SITL's start); ``"hover"``: armed in HOLD, the payload hanging at rest.
    payload_position_nwu_m
        Hover: where the payload hangs, m (paper frame; z up, the ground at z = 0).
    yaw_rad
        Heading psi (paper frame).
    quad_xy_m
        Landed: the quad's position on the ground, world x, y, m.
    payload_offset_m
        Landed: the payload's position on the ground from below the quad, world x, y, m.
    """

    kind: str = "landed"
    payload_position_nwu_m: tuple[float, float, float] = (0.0, 0.0, 2.0)
    yaw_rad: float = 0.0
    quad_xy_m: tuple[float, float] = (0.0, 0.0)
    payload_offset_m: tuple[float, float] = (0.1, 0.0)


@dataclass(frozen=True)
class Contact:
    """What the onboard controller sees of the two bodies and the cable (world NWU, SI).

    Attributes
    ----------
    quad_position_m, quad_velocity_m_s, euler_rad, euler_rate_rad_s
        The quad.
    payload_position_m
        The payload.
    cable_taut, payload_on_ground
        Cable and payload condition (the payload hangs when taut and off the ground).
    """

    quad_position_m: np.ndarray
    quad_velocity_m_s: np.ndarray
    euler_rad: np.ndarray
    euler_rate_rad_s: np.ndarray
    payload_position_m: np.ndarray
    cable_taut: bool
    payload_on_ground: bool

    @property
    def hanging(self) -> bool:
        return self.cable_taut and not self.payload_on_ground


class FlightController:
    """Arming, modes, failsafe and command handling (see the module docstring).

    Parameters
    ----------
    gain
        Hold controller gain for the current plant.
    omega_max_rad_s
        QP_OMEGA_MAX.
    model_order
        ``Airframe.model_order``: PX4 motor index of each model rotor.
    params
        Current parameters (COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_DISARM_LAND, ...).
    x
        Initial plant state (paper frame).
    spawn
        The spawn description (armed in HOLD for ``hover``, disarmed on the ground for
        ``landed``).
    """

    def __init__(
        self,
        gain: HoldGain,
        omega_max_rad_s: float,
        model_order: tuple[int, ...],
        params: Mapping[str, float],
        x: np.ndarray,
        spawn: Spawn = Spawn(),
    ) -> None:
        if spawn.kind not in SPAWN_KINDS:
            raise ValueError(f"unknown spawn kind {spawn.kind!r}; use one of {SPAWN_KINDS}")
        self.gain = gain
        self.omega_max = omega_max_rad_s
        self.model_order = tuple(model_order)
        self.params = params
        landed = spawn.kind == "landed"
        self.armed = not landed
        self.mode = Mode.HOLD
        self.failsafe = False
        self.terminated = False
        self.on_ground = landed
        self.landed_at_s: float | None = None
        self.armed_on_ground_s: float | None = None
        self.takeoff_altitude_m = math.nan
        #: "lqr" (payload hangs: HoldController) or "quad" (quad-only law).
        self.phase = "quad" if landed else "lqr"
        self._quad: QuadOnlyController | None = None
        self._aside = False
        self._hanging_s = 0.0
        self._plant = Plant.from_airframe(Airframe.from_params(params))
        self.events: list[Event] = []
        self.refused_motor_commands = 0
        self.applied_motor_commands = 0
        self.last_valid_u: np.ndarray | None = None
        self._last_u_model: list[float] = []  # last_valid_u in model rotor order
        self.last_valid_s = -math.inf
        self._streak_start_s = -math.inf
        self.stale_motor_commands = 0
        self._last_time_usec: dict[object, int] = {}
        self._last_refusal_text_s = -math.inf
        self.hold = self._new_hold(x)

    # ------------------------------------------------------------------ status
    @property
    def custom_mode(self) -> int:
        if self.terminated:
            return px4.PX4_MAIN_MANUAL << 16
        return self.mode.custom_mode

    @property
    def system_status(self) -> int:
        if self.terminated:
            return mav.MAV_STATE_FLIGHT_TERMINATION
        if self.failsafe:
            return mav.MAV_STATE_CRITICAL
        return mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        if self.mode is Mode.TAKEOFF and self.armed and not self.terminated:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if self.on_ground:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if self.mode is Mode.LAND and self.armed and not self.terminated:
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def _say(self, severity: int, text: str) -> None:
        log.info("%s", text)
        self.events.append(Event(severity, text))

    def drain_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    # ------------------------------------------------------------------ plant changes
    def set_gain(self, gain: HoldGain, omega_max_rad_s: float, x: np.ndarray) -> None:
        """New plant (a physics parameter changed): keep the hold setpoint, new gain."""
        self.gain = gain
        self.omega_max = omega_max_rad_s
        self._plant = Plant.from_airframe(Airframe.from_params(self.params))
        self._quad = None
        old = self.hold
        self.hold = HoldController(gain, omega_max_rad_s, old.setpoint, old.yaw_rad)
        self.hold.integral = old.integral.copy()
        if old.descent_m_s > 0:
            self.hold.start_descent(old.descent_m_s, old.floor_m)
        if old.climb_m_s > 0:
            self.hold.start_climb(old.climb_m_s, old.ceiling_m)

    def _new_hold(self, x: np.ndarray) -> HoldController:
        return HoldController(self.gain, self.omega_max, x[PAYLOAD_POSITION], float(x[PSI]))

    # ------------------------------------------------------------------ motor commands
    def motor_command(
        self,
        controls: np.ndarray,
        now_s: float,
        time_usec: int = 0,
        source: object = None,
        signal: bool = True,
    ) -> bool:
        """A motor command (normalized, PX4 motor order, the first 4 used).

        Parameters
        ----------
        controls
            Normalized commands in [0, 1]; any non-finite or out-of-range entry refuses the
            whole command.
        now_s
            Vehicle time, s.
        time_usec
            The sender's timestamp (0: not given). A command whose timestamp is not newer
            than the last one applied from the same ``source`` is a duplicate or arrived out
            of order: it is dropped and counted in ``stale_motor_commands``, so the network
            can never make the rotors go back in time. A jump back of more than
            ``SENDER_RESTART_US`` is taken as a restarted sender.
        source
            Who sent it (e.g. MAVLink system and component ids).
        signal
            Whether the command is also the offboard signal (MAVLink motor commands are;
            over DDS the OffboardControlMode stream is, :meth:`offboard_signal`).

        Returns
        -------
        bool
            True if it drives the rotors now (armed, OFFBOARD, valid).
        """
        try:
            values = [float(c) for c in controls[:4]]
        except (TypeError, ValueError):
            values = []
        # NaN fails every comparison, inf fails the bound: both refused with the range.
        if len(values) != 4 or not all(0.0 <= v <= 1.0 for v in values):
            self.refused_motor_commands += 1
            if now_s - self._last_refusal_text_s >= 1.0:
                self._last_refusal_text_s = now_s
                self._say(
                    mav.MAV_SEVERITY_WARNING, "Motor command refused: non-finite or outside [0,1]"
                )
            return False
        if time_usec:
            last = self._last_time_usec.get(source)
            if last is not None and time_usec <= last and last - time_usec < SENDER_RESTART_US:
                self.stale_motor_commands += 1
                return False
            if source not in self._last_time_usec and len(self._last_time_usec) >= MAX_SOURCES:
                self._last_time_usec.pop(next(iter(self._last_time_usec)))
            self._last_time_usec[source] = time_usec
        if signal:
            self.offboard_signal(now_s)
        self.last_valid_u = np.array(values)
        self._last_u_model = [values[i] for i in self.model_order]
        applied = self.armed and self.mode is Mode.OFFBOARD and not self.terminated
        if applied:
            self.applied_motor_commands += 1
        return applied

    def offboard_signal(self, now_s: float) -> None:
        """The companion's offboard signal arrived (a MAVLink motor command, or PX4's DDS
        OffboardControlMode): OFFBOARD needs it at > 2 Hz for 1 s, and its loss for
        COM_OF_LOSS_T starts the failsafe."""
        if now_s - self.last_valid_s > 1.0 / OFFBOARD_MIN_RATE_HZ:
            self._streak_start_s = now_s
        self.last_valid_s = now_s

    def offboard_available(self, now_s: float) -> bool:
        """Motor commands arriving at > 2 Hz for at least 1 s (PX4's offboard condition)."""
        return (
            now_s - self.last_valid_s <= 1.0 / OFFBOARD_MIN_RATE_HZ
            and now_s - self._streak_start_s >= OFFBOARD_MIN_STREAK_S - 1e-9
        )

    # ------------------------------------------------------------------ commands
    def arm_disarm(self, arm: bool, force: bool, now_s: float) -> int:
        """COMPONENT_ARM_DISARM. Returns a MAV_RESULT."""
        if arm:
            if self.armed:
                return mav.MAV_RESULT_ACCEPTED
            if self.terminated:
                self._say(mav.MAV_SEVERITY_CRITICAL, "Arming denied: flight terminated")
                return mav.MAV_RESULT_DENIED
            if not self.on_ground and not force:
                self._say(mav.MAV_SEVERITY_CRITICAL, "Arming denied: vehicle is not landed")
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            if self.mode is Mode.LAND and not force:
                # PX4 arms only in modes that can take off or hold (not Land, RTL, Descend).
                self._say(mav.MAV_SEVERITY_CRITICAL, "Arming denied: not possible in Land mode")
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            if self.mode is Mode.OFFBOARD and not self.offboard_available(now_s) and not force:
                self._say(mav.MAV_SEVERITY_CRITICAL, "Arming denied: no offboard signal")
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            self.armed = True
            self.armed_on_ground_s = now_s if self.on_ground else None
            self._say(mav.MAV_SEVERITY_INFO, "Armed by external command")
            return mav.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not self.on_ground and not force:
            self._say(mav.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self._disarm("Disarmed by external command" + (" (forced)" if force else ""))
        return mav.MAV_RESULT_ACCEPTED

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._say(mav.MAV_SEVERITY_INFO, text)

    def set_mode(self, mode: Mode, x: np.ndarray, now_s: float) -> int:
        """DO_SET_MODE / SET_MODE / NAV_LAND. Returns a MAV_RESULT."""
        if self.terminated:
            self._say(mav.MAV_SEVERITY_CRITICAL, "Mode change denied: flight terminated")
            return mav.MAV_RESULT_DENIED
        if mode is Mode.OFFBOARD and self.mode is not Mode.OFFBOARD:
            if not self.offboard_available(now_s):
                self._say(
                    mav.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available"
                )
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self.failsafe = False
        self._enter(mode, x)
        return mav.MAV_RESULT_ACCEPTED

    def takeoff(self, altitude_m: float, x: np.ndarray, now_s: float) -> int:
        """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` (quad above the ground). Accepted while
        disarmed too (PX4: the climb starts when armed). Returns a MAV_RESULT."""
        cable = float(self.params["QP_CABLE_LEN"])
        if not math.isfinite(altitude_m) or altitude_m < cable + 0.2:
            self._say(
                mav.MAV_SEVERITY_CRITICAL,
                f"Takeoff denied: altitude must be at least {cable + 0.2:g} m above home "
                "(the cable length + 0.2 m)",
            )
            return mav.MAV_RESULT_DENIED
        if self.terminated:
            self._say(mav.MAV_SEVERITY_CRITICAL, "Takeoff denied: flight terminated")
            return mav.MAV_RESULT_DENIED
        self.takeoff_altitude_m = float(altitude_m)
        self.failsafe = False
        if self.mode is Mode.TAKEOFF:
            self.mode = Mode.HOLD  # re-enter with the new altitude
        self._enter(Mode.TAKEOFF, x)
        return mav.MAV_RESULT_ACCEPTED

    def _enter(self, mode: Mode, x: np.ndarray) -> None:
        previous = self.mode
        self.mode = mode
        self._quad = None  # the quad-only law restarts with the new mode's references
        if mode is Mode.TAKEOFF and math.isnan(self.takeoff_altitude_m):
            self.takeoff_altitude_m = float(self.params["MIS_TAKEOFF_ALT"])
        if self.phase == "lqr":
            if mode is Mode.HOLD and previous is Mode.TAKEOFF:
                self.hold.climb_m_s = 0.0  # keep the controller: no bump at the hand-over
            elif mode is Mode.HOLD and previous is not Mode.HOLD:
                self.hold = self._new_hold(x)
            elif mode is Mode.LAND and previous is not Mode.LAND:
                if previous is not Mode.HOLD:
                    self.hold = self._new_hold(x)
                self.hold.start_descent(LAND_SPEED_M_S, GROUND_ALTITUDE_M)
            elif mode is Mode.TAKEOFF:
                self.hold = self._new_hold(x)
                self._start_lqr_climb()
        if mode is not previous:
            self._say(mav.MAV_SEVERITY_INFO, f"Mode: {mode.name}")

    def _start_lqr_climb(self) -> None:
        ceiling = self.takeoff_altitude_m - float(self.params["QP_CABLE_LEN"])
        if ceiling >= self.hold.setpoint[2]:
            self.hold.start_climb(TAKEOFF_SPEED_M_S, ceiling)
        else:
            self.hold.start_descent(TAKEOFF_SPEED_M_S, ceiling)

    # ------------------------------------------------------------------ per tick
    def update(self, now_s: float, x: np.ndarray) -> None:
        """Failsafe and land detection; call at every physics tick."""
        if (
            self.mode is Mode.OFFBOARD
            and self.armed
            and not self.terminated
            and not self.on_ground
            and now_s - self.last_valid_s > float(self.params["COM_OF_LOSS_T"])
        ):
            self._offboard_lost(now_s, x)
        if self.on_ground and self.armed and self.landed_at_s is not None:
            delay = float(self.params["COM_DISARM_LAND"])
            if delay > 0 and now_s - self.landed_at_s >= delay:
                self._disarm("Disarmed by landing")
                self.landed_at_s = None
        if self.on_ground and self.armed and self.armed_on_ground_s is not None:
            delay = float(self.params["COM_DISARM_PRFLT"])
            if delay > 0 and now_s - self.armed_on_ground_s >= delay:
                self._disarm("Disarmed: no takeoff after arming")
                self.armed_on_ground_s = None

    def touch_down(self, now_s: float) -> None:
        """The quad's landed detector set (a landing, or a fall)."""
        self.on_ground = True
        self.landed_at_s = now_s
        self.phase = "quad"
        self._quad = None
        if self.armed and self.mode is Mode.LAND:
            self._say(mav.MAV_SEVERITY_INFO, "Landing detected")
        elif self.armed or self.terminated:
            self._say(mav.MAV_SEVERITY_CRITICAL, "Landed outside Land mode")
        else:
            self._say(mav.MAV_SEVERITY_CRITICAL, "Ground impact (disarmed in the air)")

    def lift_off(self) -> None:
        """The quad's landed detector cleared."""
        self.on_ground = False
        self.landed_at_s = None
        self.armed_on_ground_s = None

    def _offboard_lost(self, now_s: float, x: np.ndarray) -> None:
        try:
            action = OffboardLossAction(int(self.params["COM_OBL_RC_ACT"]))
        except ValueError:
            action = OffboardLossAction.HOLD
        self.failsafe = True
        loss = float(self.params["COM_OF_LOSS_T"])
        self._say(
            mav.MAV_SEVERITY_CRITICAL,
            f"Failsafe: no offboard for {loss:g} s: {action.name.lower()}",
        )
        if action is OffboardLossAction.HOLD:
            self._enter(Mode.HOLD, x)
        elif action is OffboardLossAction.LAND:
            self._enter(Mode.LAND, x)
        elif action is OffboardLossAction.TERMINATE:
            self.terminated = True
            self._say(mav.MAV_SEVERITY_EMERGENCY, "Flight termination active")
        else:
            self._disarm("Disarmed by failsafe")

    def rotor_command(
        self, x: np.ndarray, dt_s: float, contact: Contact | None = None
    ) -> np.ndarray:
        """Rotor speeds (rad/s, model order) for the next control period ``dt_s``.

        ``contact`` (from the hybrid physics) chooses the law: the LQR hold while the
        payload hangs, the quad-only law otherwise; without it the payload is taken to hang.
        """
        if not self.armed or self.terminated:
            return np.zeros(4)
        if self.mode is Mode.OFFBOARD:
            if self.last_valid_u is None:
                return np.zeros(4)
            om = self.omega_max
            return np.array([u * om for u in self._last_u_model])
        if self.on_ground and self.mode is not Mode.TAKEOFF:
            return np.zeros(4)
        if contact is None:
            return self._lqr(x, dt_s, None)
        self._hanging_s = self._hanging_s + dt_s if contact.hanging else 0.0
        if self.phase == "quad" and self._hanging_s >= HANDOVER_S and self.mode is not Mode.LAND:
            # The payload hangs: the LQR takes over from the current state, same references.
            self.phase = "lqr"
            self.hold = self._new_hold(x)
            if self.mode is Mode.TAKEOFF:
                self._start_lqr_climb()
        elif self.phase == "lqr" and not contact.hanging:
            self.phase = "quad"
            self._quad = None
        if self.phase == "lqr":
            return self._lqr(x, dt_s, contact)
        return self._quad_only(contact, dt_s)

    def _lqr(self, x: np.ndarray, dt_s: float, contact: Contact | None) -> np.ndarray:
        cmd = self.hold.command(x, dt_s)
        if (
            self.mode is Mode.TAKEOFF
            and not self.hold.climbing
            and not self.hold.descending
            and abs(x[ZP] - self.hold.setpoint[2]) < TAKEOFF_DONE_M
        ):
            self._say(mav.MAV_SEVERITY_INFO, "Takeoff complete")
            self._enter(Mode.HOLD, x)
        return cmd

    def _quad_only(self, c: Contact, dt_s: float) -> np.ndarray:
        if self._quad is None:
            self._aside = False
            target = np.array(c.quad_position_m[:2], dtype=float)
            yaw = float(c.euler_rad[2])
            if self.mode is Mode.LAND and c.payload_on_ground:
                # Land beside the payload, on the side the quad already is (else to its left).
                d = target - np.asarray(c.payload_position_m[:2], float)
                r = float(np.hypot(d[0], d[1]))
                u = d / r if r > 0.01 else np.array([-math.sin(yaw), math.cos(yaw)])
                target = np.asarray(c.payload_position_m[:2], float) + LAND_BESIDE_M * u
                self._aside = True
            self._quad = QuadOnlyController(self._plant, (target[0], target[1]), yaw)
            self._quad.vz_ref_m_s = {
                Mode.TAKEOFF: TAKEOFF_SPEED_M_S,
                Mode.LAND: -LAND_FINAL_SPEED_M_S,
            }.get(self.mode, 0.0)
        if self._aside:
            # Down to LAND_ASIDE_HEIGHT_M, aside (the slack cable reaches that far), then down.
            err = float(np.hypot(*(self._quad.target_xy - c.quad_position_m[:2])))
            low = c.quad_position_m[2] <= LAND_ASIDE_HEIGHT_M
            self._quad.vz_ref_m_s = 0.0 if low and err > LAND_ASIDE_TOL_M else -LAND_FINAL_SPEED_M_S
        carried = self._plant.airframe.payload_mass_kg if c.hanging else 0.0
        return self._quad.command(
            c.quad_position_m, c.quad_velocity_m_s, c.euler_rad, c.euler_rate_rad_s, carried, dt_s
        )
