"""MAVLink telemetry -> the 16-state vector of the paper, with the age of every input.

Wire frames are NED (world) and FRD (body); the paper's are NWU and FLU. Both flips are the
fixed P = diag(1, -1, -1) (DESIGN.md), so::

    p_nwu = P p_ned,   omega_flu = P omega_frd,
    (phi, theta, psi)_paper = (roll, -pitch, -yaw)_mavlink.

ATTITUDE carries body rates; the paper's state carries Euler-angle rates, obtained with the
inverse of W(phi, theta) of eq. (1) (Omega = W eta'). The payload (position, velocity, cable
angles alpha, beta and their rates) comes from the project dialect's PAYLOAD_STATE, whose cable
angles already follow the paper (hover alpha = pi/2, beta = 0). LOCAL_POSITION_NED is the
quad's own position; it is tracked (age, cable-consistency check) but the state takes the
payload position from PAYLOAD_STATE.

The conversions are pure functions of the message fields; :class:`TelemetryState` keeps the
newest message of each kind with the time it arrived, on a clock the caller chooses (wall
clock in real time, the vehicle's clock in lockstep).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    DALPHA,
    DBETA,
    N_STATES,
    PAYLOAD_POSITION,
    PAYLOAD_VELOCITY,
    PHI,
    euler_ned_from_paper,
    euler_paper_from_ned,
    euler_rate_matrix,
    frd_to_flu,
    ned_to_nwu,
    nwu_to_ned,
)

#: Messages the 16-state vector is built from.
REQUIRED_INPUTS: tuple[str, ...] = ("ATTITUDE", "PAYLOAD_STATE")
#: Messages tracked (age) and used for checks, not for the state itself.
TRACKED_INPUTS: tuple[str, ...] = (*REQUIRED_INPUTS, "LOCAL_POSITION_NED")

#: cos(theta) below this makes W(phi, theta) too ill-conditioned to invert (|theta| > 89.4 deg).
_MIN_COS_THETA = 1e-2

_ATTITUDE_FIELDS = ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
_PAYLOAD_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "alpha", "beta", "alpha_rate", "beta_rate")
_LOCAL_FIELDS = ("x", "y", "z", "vx", "vy", "vz")
#: PAYLOAD_STATE fills the state's first entries (payload and cable), ATTITUDE the rest.
_N_PAYLOAD = PHI


class TelemetryError(QuadPayloadError, ValueError):
    """A telemetry message cannot be turned into a state (non-finite field, singular attitude)."""


class MissingInputError(TelemetryError):
    """An input the state needs has not arrived yet."""


class StaleInputError(TelemetryError):
    """An input is older than allowed; the bridge must hand control back instead of flying on.

    Attributes
    ----------
    stale
        Message name -> age in s, for every input over the limit.
    max_age_s
        The limit that was exceeded.
    """

    def __init__(self, stale: Mapping[str, float], max_age_s: float) -> None:
        self.stale = dict(stale)
        self.max_age_s = max_age_s
        parts = ", ".join(f"{name} {age * 1e3:.0f} ms old" for name, age in self.stale.items())
        super().__init__(
            f"stale telemetry ({parts}; limit {max_age_s * 1e3:.0f} ms): check the link and the "
            "stream rates, or raise --max-age"
        )


def _fields(msg: Any, names: Iterable[str]) -> np.ndarray:
    """Read float fields of a message (pymavlink object or mapping); refuse non-finite ones."""
    get = msg.get if isinstance(msg, Mapping) else lambda n: getattr(msg, n)
    try:
        values = np.array([float(get(n)) for n in names])
    except (AttributeError, KeyError, TypeError) as exc:
        raise TelemetryError(f"message lacks a numeric field: {exc}") from None
    if not np.all(np.isfinite(values)):
        bad = [n for n, v in zip(names, values, strict=True) if not math.isfinite(v)]
        raise TelemetryError(f"non-finite field(s) {', '.join(bad)} in telemetry; ignored")
    return values


def euler_rates_from_body_rates(phi: float, theta: float, omega_flu: np.ndarray) -> np.ndarray:
    """[phi', theta', psi'] (rad/s) from FLU body rates, inverting W (eq. 1) in closed form.

    Raises
    ------
    TelemetryError
        Where cos(theta) is near zero (the Z-Y-X Euler angles are singular there).
    """
    ct = math.cos(theta)
    if abs(ct) < _MIN_COS_THETA:
        raise TelemetryError(
            f"pitch {math.degrees(theta):.1f} deg: the Euler-angle rates are singular at +-90 deg"
        )
    sf, cf, tt = math.sin(phi), math.cos(phi), math.tan(theta)
    p, q, r = omega_flu
    return np.array([p + (sf * q + cf * r) * tt, cf * q - sf * r, (sf * q + cf * r) / ct])


def attitude_to_paper(msg: Any) -> np.ndarray:
    """ATTITUDE (NED/FRD) -> [phi, phi', theta, theta', psi, psi'] (paper frame, rad, rad/s)."""
    roll, pitch, yaw, p, q, r = _fields(msg, _ATTITUDE_FIELDS)
    phi, theta, psi = euler_paper_from_ned(roll, pitch, yaw)
    rates = euler_rates_from_body_rates(phi, theta, frd_to_flu(np.array([p, q, r])))
    return np.array([phi, rates[0], theta, rates[1], psi, rates[2]])


def payload_to_paper(msg: Any) -> np.ndarray:
    """PAYLOAD_STATE (NED) -> [xP, xP', yP, yP', zP, zP', alpha, alpha', beta, beta'] (NWU)."""
    f = _fields(msg, _PAYLOAD_FIELDS)
    out = np.empty(_N_PAYLOAD)
    out[PAYLOAD_POSITION] = ned_to_nwu(f[0:3])
    out[PAYLOAD_VELOCITY] = ned_to_nwu(f[3:6])
    out[[ALPHA, DALPHA, BETA, DBETA]] = f[[6, 8, 7, 9]]
    return out


def local_position_to_nwu(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """LOCAL_POSITION_NED -> (quad position, quad velocity), NWU, m and m/s."""
    f = _fields(msg, _LOCAL_FIELDS)
    return ned_to_nwu(f[0:3]), ned_to_nwu(f[3:6])


def state_from_messages(attitude: Any, payload: Any) -> np.ndarray:
    """The 16-state vector (paper order and frame) from one ATTITUDE and one PAYLOAD_STATE."""
    x = np.empty(N_STATES)
    x[:_N_PAYLOAD] = payload_to_paper(payload)
    x[_N_PAYLOAD:] = attitude_to_paper(attitude)
    return x


def attitude_fields_from_state(x: np.ndarray) -> dict[str, float]:
    """Inverse of :func:`attitude_to_paper`: ATTITUDE fields (NED/FRD) for a paper state."""
    phi, dphi, theta, dtheta, psi, dpsi = (float(v) for v in x[_N_PAYLOAD:])
    roll, pitch, yaw = euler_ned_from_paper(phi, theta, psi)
    omega_frd = frd_to_flu(euler_rate_matrix(phi, theta) @ np.array([dphi, dtheta, dpsi]))
    return {
        "roll": roll,
        "pitch": pitch,
        "yaw": yaw,
        "rollspeed": float(omega_frd[0]),
        "pitchspeed": float(omega_frd[1]),
        "yawspeed": float(omega_frd[2]),
    }


def payload_fields_from_state(x: np.ndarray) -> dict[str, float]:
    """Inverse of :func:`payload_to_paper`: PAYLOAD_STATE fields (NED) for a paper state."""
    p, v = nwu_to_ned(x[PAYLOAD_POSITION]), nwu_to_ned(x[PAYLOAD_VELOCITY])
    return {
        "x": float(p[0]), "y": float(p[1]), "z": float(p[2]),
        "vx": float(v[0]), "vy": float(v[1]), "vz": float(v[2]),
        "alpha": float(x[ALPHA]), "alpha_rate": float(x[DALPHA]),
        "beta": float(x[BETA]), "beta_rate": float(x[DBETA]),
    }  # fmt: skip


def quad_position_from_state(x: np.ndarray, cable_length_m: float) -> np.ndarray:
    """Quad position (NWU, m) implied by the payload position and cable angles (eq. 1)."""
    a, b = float(x[ALPHA]), float(x[BETA])
    rho = np.array([-math.sin(b), -math.cos(a) * math.cos(b), math.sin(a) * math.cos(b)])
    return x[PAYLOAD_POSITION] + cable_length_m * rho


@dataclass
class Sample:
    """The newest message of one kind and when it arrived.

    Attributes
    ----------
    message
        The message (pymavlink object).
    received_s
        Arrival time on the caller's clock, s.
    """

    message: Any
    received_s: float


#: A telemetry timestamp this far behind the held one means the vehicle restarted, us.
VEHICLE_RESTART_US = 5_000_000


def _stamp_us(msg: Any) -> int:
    """The vehicle's timestamp of a tracked message, us (time_usec or time_boot_ms)."""
    t_usec = getattr(msg, "time_usec", None)
    if t_usec is not None:
        return int(t_usec)
    return int(msg.time_boot_ms) * 1000


@dataclass
class TelemetryState:
    """Newest ATTITUDE, PAYLOAD_STATE and LOCAL_POSITION_NED, with arrival times.

    Parameters
    ----------
    max_age_s
        An input older than this is stale: :meth:`state` refuses to give a state.
    system_id
        Only messages from this MAVLink system are taken (others are ignored).
    """

    max_age_s: float = 0.1
    system_id: int | None = None
    samples: dict[str, Sample] = field(default_factory=dict)
    rejected: int = 0
    out_of_order: int = 0

    def update(self, msg: Any, received_s: float) -> bool:
        """Take ``msg`` if it is a tracked input with finite fields; return whether it was.

        A malformed message (non-finite field) is counted in :attr:`rejected` and otherwise
        ignored, so the previous sample of that kind keeps ageing towards staleness.
        """
        name = msg.get_type()
        if name not in TRACKED_INPUTS:
            return False
        if self.system_id is not None and msg.get_srcSystem() != self.system_id:
            return False
        try:
            if name == "ATTITUDE":
                attitude_to_paper(msg)
            elif name == "PAYLOAD_STATE":
                payload_to_paper(msg)
            else:
                local_position_to_nwu(msg)
        except TelemetryError:
            self.rejected += 1
            return False
        held = self.samples.get(name)
        if held is not None:
            t_new, t_old = _stamp_us(msg), _stamp_us(held.message)
            # Older or equal: a duplicated or reordered packet, never applied. A jump back by
            # more than VEHICLE_RESTART_US is a rebooted vehicle and starts afresh.
            if t_new <= t_old and t_old - t_new < VEHICLE_RESTART_US:
                self.out_of_order += 1
                return False
        self.samples[name] = Sample(msg, received_s)
        return True

    def ages(self, now_s: float) -> dict[str, float]:
        """Age (s) of each input received so far."""
        return {name: now_s - s.received_s for name, s in self.samples.items()}

    def check(self, now_s: float, required: Iterable[str] = REQUIRED_INPUTS) -> None:
        """Raise if a required input is missing or older than :attr:`max_age_s`."""
        missing = [n for n in required if n not in self.samples]
        if missing:
            raise MissingInputError(f"no {', '.join(missing)} received yet")
        ages = self.ages(now_s)
        stale = {n: ages[n] for n in required if ages[n] > self.max_age_s}
        if stale:
            raise StaleInputError(stale, self.max_age_s)

    def state(self, now_s: float) -> np.ndarray:
        """The 16-state vector from the newest inputs.

        Raises
        ------
        MissingInputError, StaleInputError
            If an input has not arrived or is too old.
        TelemetryError
            If the attitude is singular.
        """
        self.check(now_s)
        return state_from_messages(
            self.samples["ATTITUDE"].message, self.samples["PAYLOAD_STATE"].message
        )
