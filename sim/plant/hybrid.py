"""Hybrid cable model: taut (the paper's model) or slack, with ground contact and landing.

:class:`HybridIntegrator` has the interface of :class:`quadpayload.sim.plant.integrate.Integrator`
(``step(omega_cmd_rad_s, n_steps) -> state``, ``t_s``, ``omega``, ``ext_force_n``,
``motor_lag_s``; fixed step, deterministic, rotor saturation) and switches between

* **taut**: the paper's 16-state model, unchanged (bitwise the taut-only integrator while no
  event occurs); the cable tension comes from payload Newton,
  mP aP = -mP g E3 + T rho + F_ext;
* **slack**: quad rigid body and payload point mass, the cable exerting nothing (kernels in
  :mod:`quadpayload.sim.plant.cable_kernels`), each body possibly resting on the ground at z = 0
  (:mod:`quadpayload.sim.plant.contact`).

Transitions: taut -> slack when the tension would fall below zero, or when the payload or the
quad reaches the ground; slack -> taut when |xi_Q - xi_P| reaches Lr, through an inelastic
jerk along the cable (:func:`quadpayload.sim.plant.contact.cable_jerk`). A kernel stops before a
step in which something happens; that step is redone here with the event instant located by
bisection on the step fraction (48 halvings, ~4e-18 s at 1 kHz), the event applied, and the rest of
the step integrated in the new phase. The step grid never changes, so runs are deterministic.

Coordinates: world NWU (z up), body FLU, SI; the 16-state paper vector as in
:mod:`quadpayload.sim.plant.state`, which also lays out the 18-state body vector of the
slack phase (:mod:`quadpayload.sim.plant.cable_kernels`). See docs/ground.md.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from quadpayload.firmware_params import ModelError, SingularConfigurationError
from quadpayload.firmware_params.validate import check_positive
from quadpayload.sim.plant import cable_kernels as slack
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant import state as layout
from quadpayload.sim.plant.contact import ContactError, GroundParams, cable_jerk, ground_impact
from quadpayload.sim.plant.model import Plant, _raise_for, hover

log = logging.getLogger(__name__)

#: Bisection halvings of the step fraction when locating an event (1 ms / 2^48 ~ 4e-18 s).
BISECTION_ITERATIONS = 48
#: Events handled within one physics step before the step is finished by projection.
MAX_EVENTS_PER_STEP = 12
#: Relative cable length at which a slack cable counts as having reached Lr.
LENGTH_TOL = 1e-9

_V_PAYLOAD, _V_QUAD, _V_CABLE, _V_TENSION = 1, 2, 4, 8


@dataclass(frozen=True)
class BodyState:
    """Positions and velocities of both bodies, world NWU (z up), SI units.

    Attributes
    ----------
    quad_position_m, quad_velocity_m_s
        Quad centre (the cable's attachment point), m and m/s.
    euler_rad, euler_rate_rad_s
        Z-Y-X Euler angles (phi, theta, psi) of the quad, body FLU, rad and rad/s.
    payload_position_m, payload_velocity_m_s
        Payload point mass, m and m/s.
    """

    quad_position_m: tuple[float, float, float]
    quad_velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    payload_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    payload_velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def to_array(self) -> np.ndarray:
        """The 18-state body vector of :mod:`quadpayload.sim.plant.cable_kernels`."""
        y = np.concatenate(
            [
                np.asarray(v, float)
                for v in (
                    self.quad_position_m,
                    self.quad_velocity_m_s,
                    self.euler_rad,
                    self.euler_rate_rad_s,
                    self.payload_position_m,
                    self.payload_velocity_m_s,
                )
            ]
        )
        if y.shape != (slack.N_SLACK,):
            raise ContactError("BodyState fields must each have 3 components")
        if not np.all(np.isfinite(y)):
            raise ContactError("BodyState contains NaN or inf")
        return y

    @classmethod
    def from_array(cls, y: np.ndarray) -> BodyState:
        t = [tuple(float(v) for v in y[i : i + 3]) for i in range(0, slack.N_SLACK, 3)]
        return cls(*t)


@dataclass(frozen=True)
class Event:
    """A phase change or contact event: when, what, and the mechanical energy it removed."""

    t_s: float
    kind: str
    energy_lost_j: float = 0.0


def _rho_derivatives(alpha: float, beta: float):
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    rho = np.array([-sb, -ca * cb, sa * cb])
    d_alpha = np.array([0.0, sa * cb, ca * cb])
    d_beta = np.array([-cb, ca * sb, -sa * sb])
    return rho, d_alpha, d_beta


def taut_to_bodies(x: np.ndarray, cable_length_m: float) -> np.ndarray:
    """Body state (18) of the taut paper state x (16): xi_Q = xi_P + Lr rho(alpha, beta)."""
    rho, d_alpha, d_beta = _rho_derivatives(x[layout.ALPHA], x[layout.BETA])
    y = np.empty(slack.N_SLACK)
    xp, vp = x[layout.PAYLOAD_POSITION], x[layout.PAYLOAD_VELOCITY]
    y[layout.BODY_QUAD_POSITION] = xp + cable_length_m * rho
    y[layout.BODY_QUAD_VELOCITY] = vp + cable_length_m * (
        d_alpha * x[layout.DALPHA] + d_beta * x[layout.DBETA]
    )
    y[layout.BODY_EULER_ANGLES] = x[layout.EULER_ANGLES]
    y[layout.BODY_EULER_RATES] = x[layout.EULER_RATES]
    y[layout.BODY_PAYLOAD_POSITION] = xp
    y[layout.BODY_PAYLOAD_VELOCITY] = vp
    return y


def cable_angles(y: np.ndarray, alpha_ref: float = 0.5 * math.pi) -> tuple[float, float, float]:
    """(alpha, beta, |d|) of the direction payload -> quad in the body state y.

    alpha is taken as the branch closest to ``alpha_ref``; with |d| = 0 the hanging angles.
    """
    d = y[layout.BODY_QUAD_POSITION] - y[layout.BODY_PAYLOAD_POSITION]
    dist = float(np.linalg.norm(d))
    if dist < 1e-12:
        return 0.5 * math.pi, 0.0, dist
    n = d / dist
    beta = math.asin(min(1.0, max(-1.0, -n[0])))
    alpha = math.atan2(n[2], -n[1])
    alpha += 2.0 * math.pi * round((alpha_ref - alpha) / (2.0 * math.pi))
    return alpha, beta, dist


def bodies_to_paper(y: np.ndarray, alpha_ref: float = 0.5 * math.pi) -> np.ndarray:
    """Best-effort paper state (16) of a body state: cable angles of the direction payload ->
    quad, angle rates from the relative velocity across it divided by the distance |d| (the
    paper's Lr when taut). The distance itself is not part of the paper state."""
    alpha, beta, dist = cable_angles(y, alpha_ref)
    _, d_alpha, d_beta = _rho_derivatives(alpha, beta)
    x = np.empty(layout.N_STATES)
    x[layout.PAYLOAD_POSITION] = y[layout.BODY_PAYLOAD_POSITION]
    x[layout.PAYLOAD_VELOCITY] = y[layout.BODY_PAYLOAD_VELOCITY]
    x[layout.ALPHA], x[layout.BETA] = alpha, beta
    if dist < 1e-12:
        x[layout.DALPHA] = x[layout.DBETA] = 0.0
    else:
        v_rel = y[layout.BODY_QUAD_VELOCITY] - y[layout.BODY_PAYLOAD_VELOCITY]
        x[layout.DALPHA] = float(v_rel @ d_alpha) / (dist * math.cos(beta) ** 2)
        x[layout.DBETA] = float(v_rel @ d_beta) / dist
    x[layout.EULER_ANGLES] = y[layout.BODY_EULER_ANGLES]
    x[layout.EULER_RATES] = y[layout.BODY_EULER_RATES]
    return x


def bodies_to_taut(y: np.ndarray, plant: Plant, alpha_ref: float) -> np.ndarray:
    """Paper state of two free bodies whose distance has just reached Lr.

    The bodies are moved apart along the cable to exactly Lr about their centre of mass
    (potential energy unchanged; the move is below 1e-9 Lr; the quad alone if that would put
    the payload below the ground) and the relative velocity along
    the cable is removed by a momentum-conserving impulse (it is already zero after a jerk).
    """
    mP, mQ, Lr = plant.params[0], plant.params[1], plant.params[2]
    m = mP + mQ
    d = y[layout.BODY_QUAD_POSITION] - y[layout.BODY_PAYLOAD_POSITION]
    n = d / np.linalg.norm(d)
    v_rel = y[layout.BODY_QUAD_VELOCITY] - y[layout.BODY_PAYLOAD_VELOCITY]
    v_rel = v_rel - float(n @ v_rel) * n
    v_cm = (mQ * y[layout.BODY_QUAD_VELOCITY] + mP * y[layout.BODY_PAYLOAD_VELOCITY]) / m
    z = y.copy()
    r_cm = (mQ * y[layout.BODY_QUAD_POSITION] + mP * y[layout.BODY_PAYLOAD_POSITION]) / m
    z[layout.BODY_QUAD_POSITION] = r_cm + (mP / m) * Lr * n
    z[layout.BODY_PAYLOAD_POSITION] = r_cm - (mQ / m) * Lr * n
    if z[layout.B_ZP] < 0.0 <= y[layout.B_ZP]:
        # Never below the ground: leave the payload where it is and move the quad alone.
        z[layout.BODY_PAYLOAD_POSITION] = y[layout.BODY_PAYLOAD_POSITION]
        z[layout.BODY_QUAD_POSITION] = y[layout.BODY_PAYLOAD_POSITION] + Lr * n
    z[layout.BODY_QUAD_VELOCITY] = v_cm + (mP / m) * v_rel
    z[layout.BODY_PAYLOAD_VELOCITY] = v_cm - (mQ / m) * v_rel
    return bodies_to_paper(z, alpha_ref)


class HybridIntegrator:
    """Fixed-step integration of quad, cable (taut or slack) and payload with ground contact.

    Parameters
    ----------
    plant
        The plant.
    x
        Initial paper state (16), taut cable; copied. Use :meth:`from_bodies` or
        :meth:`on_ground` for a slack start.
    dt_s
        Physics step, s.
    motor_lag_s
        First-order motor time constant, s; 0 for ideal motors.
    omega
        Initial rotor speeds, rad/s (hover speeds if None).
    t_s
        Initial time, s.
    ext_force_n
        External force on the payload, N, world frame (held over each :meth:`step` call);
        the quad's drag: :attr:`quad_drag_n_s_m` (0 at first), :attr:`air_nwu_m_s` (:mod:`.drag`).
    ground
        Ground parameters; None removes the ground (cable model only).
    track_work
        Integrate the work of the rotors and of ``ext_force_n`` (:attr:`input_work_j`), for
        energy bookkeeping; costs about 10-25 % more per taut step (benchmarks/hybrid.py).

    Raises
    ------
    ContactError
        If a body starts below the ground or the cable is longer than Lr.
    """

    def __init__(
        self,
        plant: Plant,
        x: np.ndarray,
        dt_s: float = 1e-3,
        motor_lag_s: float = 0.0,
        omega: np.ndarray | None = None,
        t_s: float = 0.0,
        ext_force_n: np.ndarray | None = None,
        ground: GroundParams | None = GroundParams(),  # noqa: B008 (frozen, immutable)
        track_work: bool = False,
    ) -> None:
        self._setup(plant, dt_s, motor_lag_s, omega, t_s, ext_force_n, ground, track_work)
        x = np.array(x, dtype=float)
        if x.shape != (layout.N_STATES,) or not np.all(np.isfinite(x)):
            raise ModelError(f"state must be 16 finite values, got shape {x.shape}")
        if (
            abs(math.cos(x[layout.BETA])) < kernels.SINGULAR_COS
            or abs(math.cos(x[layout.THETA])) < 1e-9
        ):
            raise SingularConfigurationError("the taut model needs cos(beta), cos(theta) != 0")
        self._taut = True
        self._x = x
        self._y = taut_to_bodies(x, self.plant.params[2])
        self._check_above_ground(self._y)
        self._alpha_ref = float(x[layout.ALPHA])
        self._st[slack.S_SINCE] = self._gp[slack.G_EXIT]
        self._st[slack.S_TENSION] = self._tension_now()

    @classmethod
    def from_bodies(
        cls,
        plant: Plant,
        bodies: BodyState,
        *,
        dt_s: float = 1e-3,
        motor_lag_s: float = 0.0,
        omega: np.ndarray | None = None,
        t_s: float = 0.0,
        ext_force_n: np.ndarray | None = None,
        ground: GroundParams | None = GroundParams(),  # noqa: B008
        track_work: bool = False,
    ) -> HybridIntegrator:
        """Start with a slack cable from the two bodies' states (rotors off if omega is None).

        A body within 1e-9 m of its ground height and not moving up starts resting there (its
        vertical velocity, and for the quad its angular rates, are set to zero). The cable
        goes taut by itself once the distance reaches Lr.
        """
        self = cls.__new__(cls)
        if omega is None:
            omega = np.zeros(layout.N_INPUTS)
        self._setup(plant, dt_s, motor_lag_s, omega, t_s, ext_force_n, ground, track_work)
        y = bodies.to_array()
        self._check_above_ground(y, tol_m=1e-9)
        lr = self.plant.params[2]
        dist = float(slack.cable_distance(y))
        if dist > lr * (1.0 + LENGTH_TOL) + 1e-12:
            raise ContactError(
                f"quad and payload are {dist:.6g} m apart, more than the cable length "
                f"QP_CABLE_LEN = {lr:g} m; move the payload closer"
            )
        if ground is not None:
            if y[layout.B_ZQ] <= ground.gear_height_m + 1e-9 and y[layout.B_VZQ] <= 0.0:
                y[layout.B_ZQ], y[layout.B_VZQ] = ground.gear_height_m, 0.0
                y[layout.BODY_EULER_RATES] = 0.0
                self._flags[slack.F_QG] = 1
                self._flags[slack.F_LANDED] = 1
            if y[layout.B_ZP] <= 1e-9 and y[layout.B_VZP] <= 0.0:
                y[layout.B_ZP], y[layout.B_VZP] = 0.0, 0.0
                self._flags[slack.F_PG] = 1
        self._st[slack.S_SINCE] = max(self._gp[slack.G_ENTER], self._gp[slack.G_EXIT])
        self._taut = False
        self._y = y
        self._x = np.zeros(layout.N_STATES)
        self._alpha_ref = 0.5 * math.pi
        return self

    @classmethod
    def on_ground(
        cls,
        plant: Plant,
        quad_xy_m: tuple[float, float] = (0.0, 0.0),
        payload_offset_m: tuple[float, float] = (0.0, 0.0),
        yaw_rad: float = 0.0,
        **kwargs,
    ) -> HybridIntegrator:
        """Landed and at rest: quad on its gear at ``quad_xy_m``, level, yaw ``yaw_rad``;
        payload on the ground ``payload_offset_m`` (world x, y) from below the quad; rotors
        off. Keyword arguments as for :meth:`from_bodies`."""
        ground = kwargs.get("ground", GroundParams())
        if ground is None:
            raise ContactError("on_ground needs ground parameters, not None")
        qx, qy = quad_xy_m
        ox, oy = payload_offset_m
        bodies = BodyState(
            quad_position_m=(qx, qy, ground.gear_height_m),
            euler_rad=(0.0, 0.0, yaw_rad),
            payload_position_m=(qx + ox, qy + oy, 0.0),
        )
        return cls.from_bodies(plant, bodies, **kwargs)

    def _setup(self, plant, dt_s, motor_lag_s, omega, t_s, ext_force_n, ground, track_work):
        self.plant = plant
        self.dt_s = float(dt_s)
        self.motor_lag_s = float(motor_lag_s)
        self.t_s = float(t_s)
        check_positive("dt_s", self.dt_s, ModelError)
        check_positive("motor_lag_s", self.motor_lag_s, ModelError, allow_zero=True)
        if omega is None:
            omega = hover(plant).u0
        self.omega = np.array(omega, dtype=float)
        if self.omega.shape != (layout.N_INPUTS,) or not np.all(np.isfinite(self.omega)):
            raise ModelError("omega must be 4 finite rotor speeds, rad/s")
        self.ext_force_n = np.zeros(3) if ext_force_n is None else np.array(ext_force_n, float)
        self.quad_drag_n_s_m, self.air_nwu_m_s = 0.0, np.zeros(3)
        self.ground = ground
        self.track_work = bool(track_work)
        g = ground if ground is not None else GroundParams()
        self._ws = np.zeros(slack.N_WS)
        self._gp = self._ws[slack.W_GP : slack.W_FLAGS]
        self._gp[:] = np.array(
            [
                g.gear_height_m,
                g.friction_quad,
                g.friction_payload,
                g.tension_eps_n,
                g.landed_enter_s,
                g.landed_exit_s,
                1.0 if ground is not None else 0.0,
            ]
        )
        ws = self._ws
        self._flags = ws[slack.W_FLAGS : slack.W_ST]
        self._st = ws[slack.W_ST : slack.W_CACHE]
        self._cache = ws[slack.W_CACHE : slack.W_PREV]
        self._xprev = ws[slack.W_PREV : slack.W_PREV + layout.N_STATES]
        self._p, self._mixer = plant.params, plant.mixer
        self._omax = float(plant.omega_max_rad_s)
        self._events: deque[Event] = deque(maxlen=1000)
        self._warned = False

    def set_plant(self, plant: Plant) -> None:
        """Go on from the current state with another plant (a physics parameter changed):
        its masses, geometry and rotor limit from the next step on. The rotor speeds are
        clipped to the new limit, and the stage the taut kernel cached (computed with the
        old plant) is dropped."""
        self.plant = plant
        self._p, self._mixer = plant.params, plant.mixer
        self._omax = float(plant.omega_max_rad_s)
        self.omega = np.clip(self.omega, 0.0, self._omax)
        self._cache[slack.C_VALID] = 0.0

    def _check_above_ground(self, y: np.ndarray, tol_m: float = 0.0) -> None:
        if self.ground is None:
            return
        if y[layout.B_ZP] < -tol_m:
            raise ContactError(
                f"the payload starts {-y[layout.B_ZP]:.3g} m below the ground (z = 0); "
                "start higher, e.g. hover(plant, position_m=(0, 0, 1))"
            )
        if y[layout.B_ZQ] < self.ground.gear_height_m - tol_m:
            raise ContactError(
                f"the quad's centre starts at z = {y[layout.B_ZQ]:.3g} m, below its gear height "
                f"{self.ground.gear_height_m:g} m (GroundParams.gear_height_m)"
            )

    # ----------------------------------------------------------------------------- stepping

    def step(self, omega_cmd_rad_s: np.ndarray, n_steps: int = 1) -> np.ndarray:
        """Hold ``omega_cmd`` (saturated to [0, omega_max]) for ``n_steps`` physics steps.

        Returns :attr:`x` (taut: the integrator's own array, copy to keep it).

        Raises
        ------
        ModelError
            For a non-finite command or external force (nothing is applied), or if the state
            becomes singular or non-finite.
        """
        cmd = np.asarray(omega_cmd_rad_s, dtype=float)
        shapes = (cmd.shape, np.shape(self.ext_force_n), np.shape(self.air_nwu_m_s))
        if shapes != ((layout.N_INPUTS,), (3,), (3,)):
            raise ModelError(
                f"omega_cmd, ext_force_n, air_nwu_m_s: shapes (4,), (3,), (3,), not {shapes}"
            )
        ext = self._forces()
        n = int(n_steps)
        if n < 0:
            raise ModelError(f"n_steps must be >= 0, got {n_steps}")
        p, mixer, dt, st, ws = self._p, self._mixer, self.dt_s, self._st, self._ws
        lag, omax, track = self.motor_lag_s, self._omax, self.track_work
        done = 0
        while done < n:
            if self._taut:
                status, k = slack.taut_steps(
                    self._x, cmd, self.omega, mixer, ext, p, dt, n - done, lag, omax, ws, track
                )
            else:
                st[slack.S_QLIFT] = st[slack.S_PLIFT] = -1.0
                status, k = slack.slack_steps(
                    self._y, cmd, self.omega, mixer, ext, p, dt, n - done, lag, omax, ws, track
                )
                for idx, kind in (
                    (slack.S_QLIFT, "quad_liftoff"),
                    (slack.S_PLIFT, "payload_liftoff"),
                ):
                    if st[idx] >= 0:
                        self._log(self.t_s + (done + st[idx]) * dt, kind, 0.0)
            done += k
            if status == slack.EVENT:
                if self._taut:
                    self._x[:] = self._xprev
                # The kernel already applied this step's motor-lag update and lift-offs.
                self._event_step(ext, self.t_s + done * dt)
                done += 1
            elif status != slack.OK:
                self.t_s += done * dt
                if self._taut or status == slack.NONFINITE_INPUT:
                    _raise_for(status, self._x)
                raise SingularConfigurationError(
                    f"the quad's Euler angles reached theta = {self._y[layout.B_THETA]:.6g} rad "
                    "(cos(theta) = 0), where Z-Y-X angles are singular"
                )
        self.t_s += done * dt
        return self._x if self._taut else self.x

    def _try(self, taut: bool, state: np.ndarray, ext: np.ndarray, h: float):
        """Advance ``state`` by h in the given phase: (end state, work J, violation bits)."""
        p, mixer, gp = self.plant.params, self.plant.mixer, self._gp
        if taut:
            end = np.empty(layout.N_STATES)
            status, work = slack.taut_advance(
                state, self.omega, mixer, ext, p, h, end, self.track_work
            )
            if status == slack.OK:
                status, tension = slack.taut_tension(end, self.omega, mixer, ext, p)
            if status != slack.OK:
                _raise_for(status, end)
            v = _V_TENSION if tension < -gp[slack.G_EPS] else 0
            if gp[slack.G_ENABLED] != 0.0:
                if end[4] < 0.0:
                    v |= _V_PAYLOAD
                if slack.quad_height(end, p) < gp[slack.G_GEAR]:
                    v |= _V_QUAD
            return end, work, v
        end = np.empty(slack.N_SLACK)
        status, work = slack.slack_advance(
            state, self.omega, mixer, ext, p, gp, self._flags, h, end, self.track_work
        )
        if status != slack.OK:
            raise SingularConfigurationError(
                "the quad's Euler angles reached cos(theta) = 0 during a slack-cable step"
            )
        return end, work, int(slack.slack_violation(end, p, gp, self._flags))

    def _event_step(self, ext: np.ndarray, t_start: float) -> None:
        """Redo one physics step from its start, locating and applying the events in it."""
        dt = self.dt_s
        taut = self._taut
        state = (self._x if taut else self._y).copy()
        remaining = dt
        work = 0.0
        for _ in range(MAX_EVENTS_PER_STEP):
            # A body on the ground held at the cable's length (a payload dragged, a quad
            # pulled) keeps meeting the cable constraint: locating it again and again would
            # never end. Then only the ground events are located; the cable is restored at the
            # end of each segment, horizontally (potential energy unchanged), with a jerk.
            persistent = not taut and self._resting_at_length(state)
            mask = ~_V_CABLE if persistent else -1
            end, w, viol = self._try(taut, state, ext, remaining)
            if not viol & mask:
                state, work = end, work + w
                if viol:
                    state = self._shorten_horizontally(state)
                    taut, state = self._apply_events(False, state, _V_CABLE, t_start + dt)
                break
            lo, hi, hi_viol = 0.0, remaining, viol
            for _ in range(BISECTION_ITERATIONS):
                mid = 0.5 * (lo + hi)
                if not lo < mid < hi:
                    break
                _, _, v = self._try(taut, state, ext, mid)
                if v & mask:
                    hi, hi_viol = mid, v
                else:
                    lo = mid
            if lo > 0.0:
                state, w, v = self._try(taut, state, ext, lo)
                work += w
                if persistent and v & _V_CABLE:
                    state = self._shorten_horizontally(state)
            remaining -= lo
            taut, state = self._apply_events(taut, state, hi_viol, t_start + (dt - remaining))
        else:
            (log.debug if self._warned else log.warning)(
                "more than %d contact/cable events in one step at t = %.6f s; the step "
                "is finished by projection",
                MAX_EVENTS_PER_STEP,
                t_start,
            )
            self._warned = True
            if taut:
                taut, state = False, taut_to_bodies(state, self.plant.params[2])
            end, w, _ = self._try(False, state, ext, remaining)
            state, work = self._project(end), work + w
        self._taut = taut
        if taut:
            self._x = state
            self._cache[slack.C_VALID] = 0.0
            self._st[slack.S_TENSION] = self._tension_now()
        else:
            self._y = state
            self._st[slack.S_TENSION] = 0.0
        self._st[slack.S_WORK] += work
        slack.update_landed(self._flags, self._st, dt, self._gp)

    def _apply_events(self, taut: bool, state: np.ndarray, viol: int, t_s: float):
        """Apply the events flagged in ``viol`` at ``state``; returns the new (taut, state)."""
        p, gp, flags = self.plant.params, self._gp, self._flags
        mP, mQ, lr = p[0], p[1], p[2]
        e_before = self._energy_of(taut, state)
        y = taut_to_bodies(state, lr) if taut else state.copy()
        if taut:
            self._alpha_ref = float(state[layout.ALPHA])
            kinds = ["slack"]
        else:
            kinds = []
        if viol & _V_PAYLOAD:
            y[layout.B_ZP] = 0.0
            y[layout.BODY_PAYLOAD_VELOCITY] = ground_impact(
                y[layout.BODY_PAYLOAD_VELOCITY], gp[slack.G_MU_P]
            )
            flags[slack.F_PG] = 1
            kinds.append("payload_touchdown")
        if viol & _V_QUAD:
            y[layout.B_ZQ] = gp[slack.G_GEAR]
            y[layout.BODY_QUAD_VELOCITY] = ground_impact(
                y[layout.BODY_QUAD_VELOCITY], gp[slack.G_MU_Q]
            )
            y[layout.BODY_EULER_RATES] = 0.0
            flags[slack.F_QG] = 1
            self._st[slack.S_SINCE] = 0.0
            kinds.append("quad_touchdown")
        go_taut = False
        dist = float(slack.cable_distance(y))
        if viol != _V_TENSION and dist >= lr * (1.0 - LENGTH_TOL):
            vq, vp, impulse = cable_jerk(
                mQ,
                mP,
                y[layout.BODY_QUAD_POSITION],
                y[layout.BODY_QUAD_VELOCITY],
                y[layout.BODY_PAYLOAD_POSITION],
                y[layout.BODY_PAYLOAD_VELOCITY],
                quad_on_ground=bool(flags[slack.F_QG]),
                payload_on_ground=bool(flags[slack.F_PG]),
                quad_hold_ns=self._quad_net_weight_n(y) * self.dt_s,
                payload_hold_ns=(mP * p[3] - float(self.ext_force_n[2])) * self.dt_s,
            )
            if impulse > 0.0:
                y[layout.BODY_QUAD_VELOCITY], y[layout.BODY_PAYLOAD_VELOCITY] = vq, vp
                kinds.append("jerk")
                if flags[slack.F_PG] and vp[2] > 0.0:
                    flags[slack.F_PG] = 0
                    kinds.append("payload_liftoff")
                if flags[slack.F_QG] and vq[2] > 0.0:
                    flags[slack.F_QG] = 0
                    self._st[slack.S_SINCE] = 0.0
                    kinds.append("quad_liftoff")
            separating = impulse > 0.0 or bool(viol & _V_CABLE)
            go_taut = separating and not flags[slack.F_QG] and not flags[slack.F_PG]
        if go_taut:
            x = bodies_to_taut(y, self.plant, self._alpha_ref)
            status, tension = slack.taut_tension(x, self.omega, self.plant.mixer, self._forces(), p)
            if status == slack.OK and tension >= -gp[slack.G_EPS]:
                self._alpha_ref = float(x[layout.ALPHA])
                kinds.append("taut")
                self._log(t_s, "+".join(kinds), e_before - self._energy_of(True, x))
                return True, x
        if kinds:
            self._log(t_s, "+".join(kinds), e_before - self._energy_of(False, y))
        return False, y

    def _quad_net_weight_n(self, y: np.ndarray) -> float:
        """Weight of the quad minus the vertical rotor thrust at body state y, N."""
        phi, theta = y[layout.B_EULER], y[layout.B_THETA]
        f_body = self.plant.mixer[0:3] @ (self.omega**2)
        row = np.array(
            [-math.sin(theta), math.cos(theta) * math.sin(phi), math.cos(theta) * math.cos(phi)]
        )
        return float(self.plant.params[1] * self.plant.params[3] - row @ f_body)

    def _resting_at_length(self, y: np.ndarray) -> bool:
        on_ground = self._flags[slack.F_QG] != 0 or self._flags[slack.F_PG] != 0
        lr = self.plant.params[2]
        return on_ground and float(slack.cable_distance(y)) >= lr * (1.0 - LENGTH_TOL)

    def _shorten_horizontally(self, y: np.ndarray) -> np.ndarray:
        """Bring the bodies back to distance Lr: horizontally about their common horizontal
        centre of mass (heights, hence potential energy, unchanged) as far as that goes; the
        rest (a cable near vertical) by moving the airborne body along the cable toward the
        resting one, i.e. down toward the ground (potential energy only decreases)."""
        mP, mQ, lr = self.plant.params[0], self.plant.params[1], self.plant.params[2]
        z = y.copy()
        d = y[layout.BODY_QUAD_POSITION] - y[layout.BODY_PAYLOAD_POSITION]
        r = math.hypot(d[0], d[1])
        target = math.sqrt(max(lr * lr - d[2] * d[2], 0.0))
        if r > target and r > 0.0:
            shift = (r - target) / r * np.array([d[0], d[1]])
            z[0:2] -= shift * (mP / (mP + mQ))
            z[12:14] += shift * (mQ / (mP + mQ))
        d = z[layout.BODY_QUAD_POSITION] - z[layout.BODY_PAYLOAD_POSITION]
        dist = float(np.linalg.norm(d))
        if dist > lr:
            excess = (dist - lr) / dist * d
            if self._flags[slack.F_PG] != 0 and self._flags[slack.F_QG] == 0:
                z[layout.BODY_QUAD_POSITION] -= excess
            elif self._flags[slack.F_QG] != 0 and self._flags[slack.F_PG] == 0:
                z[layout.BODY_PAYLOAD_POSITION] += excess
        return z

    def _project(self, y: np.ndarray) -> np.ndarray:
        """Last resort after too many events in one step: put bodies back within limits."""
        y = self._shorten_horizontally(y)
        if self.ground is not None:
            if y[layout.B_ZP] < 0.0:
                y[layout.B_ZP], y[layout.B_VZP] = 0.0, max(y[layout.B_VZP], 0.0)
            if y[layout.B_ZQ] < self.ground.gear_height_m:
                y[layout.B_ZQ], y[layout.B_VZQ] = (
                    self.ground.gear_height_m,
                    max(y[layout.B_VZQ], 0.0),
                )
        return y

    def _forces(self) -> np.ndarray:
        """The kernels' ext: the payload's force, then the air and the quad's drag if any."""
        ext, k = np.ascontiguousarray(self.ext_force_n, dtype=float), self.quad_drag_n_s_m
        return ext if k == 0.0 else np.concatenate((ext, self.air_nwu_m_s, (k,)), dtype=float)

    def _log(self, t_s: float, kind: str, lost_j: float) -> None:
        self._events.append(Event(float(t_s), kind, float(lost_j)))
        log.debug("t = %.6f s: %s (%.3g J removed)", t_s, kind, lost_j)

    def _tension_now(self) -> float:
        status, tension = slack.taut_tension(
            self._x,
            self.omega,
            self.plant.mixer,
            self._forces(),
            self.plant.params,
        )
        return float(tension) if status == slack.OK else math.nan

    def _energy_of(self, taut: bool, state: np.ndarray) -> float:
        if taut:
            return float(kernels.energy(state, self.plant.params))
        return float(slack.slack_energy(state, self.plant.params))

    # ---------------------------------------------------------------------------- read-outs

    @property
    def x(self) -> np.ndarray:
        """Paper state (16). Taut: the exact state (the integrator's own array). Slack: a
        best-effort copy (:func:`bodies_to_paper`: cable angles of the direction payload ->
        quad, rates across it divided by the actual distance, which is < Lr)."""
        if self._taut:
            return self._x
        return bodies_to_paper(self._y, self._alpha_ref)

    @property
    def bodies(self) -> BodyState:
        """Both bodies in the world frame (a snapshot)."""
        return BodyState.from_array(self._body_array())

    def _body_array(self) -> np.ndarray:
        return taut_to_bodies(self._x, self.plant.params[2]) if self._taut else self._y

    @property
    def cable_taut(self) -> bool:
        """True while the paper's taut model is in use."""
        return self._taut

    def cached_accelerations(self) -> np.ndarray | None:
        """q'' (8) of the taut state at the current speeds and external force, read from the
        stage the last step cached for the next one (no model evaluation); None when the
        cache does not hold it (slack, after an event, inputs changed since, motor lag)."""
        if not self._taut:
            return None
        out = np.empty(8)
        if slack.cached_accelerations(self._x, self.omega, self._forces(), self._ws, out):
            return out
        return None

    @property
    def tension_n(self) -> float:
        """Cable tension, N (0 when slack)."""
        return float(self._st[slack.S_TENSION]) if self._taut else 0.0

    @property
    def quad_on_ground(self) -> bool:
        return bool(self._flags[slack.F_QG])

    @property
    def payload_on_ground(self) -> bool:
        return bool(self._flags[slack.F_PG])

    @property
    def landed(self) -> bool:
        """Landed detector: set after the quad has rested GroundParams.landed_enter_s, cleared
        after it has been airborne GroundParams.landed_exit_s."""
        return bool(self._flags[slack.F_LANDED])

    @property
    def quad_position_m(self) -> np.ndarray:
        return self._body_array()[0:3].copy()

    @property
    def quad_velocity_m_s(self) -> np.ndarray:
        return self._body_array()[3:6].copy()

    @property
    def payload_position_m(self) -> np.ndarray:
        return self._body_array()[12:15].copy()

    @property
    def payload_velocity_m_s(self) -> np.ndarray:
        return self._body_array()[15:18].copy()

    @property
    def euler_rad(self) -> np.ndarray:
        """Z-Y-X Euler angles (phi, theta, psi), rad (paper frame)."""
        return self._body_array()[6:9].copy()

    @property
    def euler_rate_rad_s(self) -> np.ndarray:
        return self._body_array()[9:12].copy()

    @property
    def cable_distance_m(self) -> float:
        """|xi_Q - xi_P|, m (Lr when taut)."""
        return float(self.plant.params[2]) if self._taut else float(slack.cable_distance(self._y))

    @property
    def swing_angle_rad(self) -> float:
        """Angle between the cable (payload -> quad) and the upward vertical, rad."""
        y = self._body_array()
        d = y[layout.BODY_QUAD_POSITION] - y[layout.BODY_PAYLOAD_POSITION]
        dist = float(np.linalg.norm(d))
        return 0.0 if dist == 0.0 else math.acos(min(1.0, max(-1.0, d[2] / dist)))

    @property
    def energy_j(self) -> float:
        """Mechanical energy T + U of quad and payload, J (eq. (2) in both phases)."""
        return self._energy_of(self._taut, self._x if self._taut else self._y)

    @property
    def input_work_j(self) -> float:
        """Work done so far by the rotors and ``ext_force_n``, J (needs ``track_work``)."""
        if not self.track_work:
            raise ModelError("input work is only integrated with track_work=True")
        return float(self._st[slack.S_WORK])

    @property
    def events(self) -> tuple[Event, ...]:
        """The last (up to 1000) events, oldest first."""
        return tuple(self._events)
