"""The paper's 8-DOF Euler-Lagrange plant: M(q) q'' = f(q, q', u), hover and linearization.

State order (paper, eq. 9)::

    x = [xP, xP', yP, yP', zP, zP', alpha, alpha', beta, beta',
         phi, phi', theta, theta', psi, psi']

in the paper frame (world NWU, z up; body FLU), SI units. Inputs are the four rotor speeds
omega (rad/s) in the model's rotor order, which for a '+' frame is the paper's (front, left,
rear, right); :attr:`quadpayload.firmware_params.Airframe.model_order` maps them to PX4 motors.

M(q) and f were derived symbolically (:mod:`quadpayload.sim.plant.derivation`) and compiled with
numba (:mod:`quadpayload.sim.plant.kernels`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from quadpayload.firmware_params import Airframe, ModelError, SingularConfigurationError
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    COORDINATES,
    N_COORDINATES,
    N_INPUTS,
    N_STATES,
    PAYLOAD_POSITION,
    RATES,
    THETA,
)


@dataclass(frozen=True)
class Plant:
    """Numeric form of an airframe for the compiled kernels.

    Attributes
    ----------
    airframe
        The airframe it was made from.
    params
        [mP, mQ, Lr, g, Ix, Iy, Iz] in kg, m, m/s^2, kg m^2.
    mixer
        6 x 4 body wrench per squared rotor speed (model rotor order), see
        :attr:`quadpayload.firmware_params.Airframe.mixer`.
    """

    airframe: Airframe
    params: np.ndarray = field(repr=False)
    mixer: np.ndarray = field(repr=False)

    @classmethod
    def from_airframe(cls, airframe: Airframe) -> Plant:
        p = np.array(
            [
                airframe.payload_mass_kg,
                airframe.quad_mass_kg,
                airframe.cable_length_m,
                airframe.gravity_m_s2,
                *airframe.inertia_kg_m2,
            ],
            dtype=float,
        )
        mixer = np.ascontiguousarray(airframe.mixer, dtype=float)
        p.setflags(write=False)
        mixer.setflags(write=False)
        return cls(airframe, p, mixer)

    @property
    def omega_max_rad_s(self) -> float:
        return self.airframe.omega_max_rad_s


_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


def _as_vector(v: np.ndarray | None, n: int, what: str) -> np.ndarray:
    if v is None:
        return _ZERO3 if n == 3 else np.zeros(n)
    v = np.asarray(v, dtype=float)
    if v.shape != (n,):
        raise ModelError(f"{what} must have shape ({n},), got {v.shape}")
    return v


def _as_state(x: np.ndarray) -> np.ndarray:
    x = _as_vector(x, N_STATES, "state")
    if not np.all(np.isfinite(x)):
        raise ModelError("state contains NaN or inf")
    return x


def _raise_for(status: int, x: np.ndarray) -> None:
    if status == kernels.SINGULAR:
        raise SingularConfigurationError(
            f"M(q) is singular at beta = {x[BETA]:.6g} rad, theta = {x[THETA]:.6g} rad: "
            "the model needs cos(beta) != 0 (cable angles) and cos(theta) != 0 (Euler angles)"
        )
    if status == kernels.NONFINITE:
        raise ModelError("the state became non-finite during integration")
    if status == kernels.NONFINITE_INPUT:
        raise ModelError("state, rotor speeds or external force contain NaN or inf")


def accelerations(
    plant: Plant,
    x: np.ndarray,
    omega: np.ndarray,
    ext_force_n: np.ndarray | None = None,
    quad_drag_n_s_m: float = 0.0,
    air_nwu_m_s: np.ndarray | None = None,
) -> np.ndarray:
    """Generalized accelerations q'' (8) = M(q)^-1 f(q, q', omega).

    Parameters
    ----------
    plant
        The plant.
    x
        State (16, paper order).
    omega
        Rotor speeds, rad/s (4, model order).
    ext_force_n
        Optional external force on the payload, N, world frame (e.g. wind).
    quad_drag_n_s_m, air_nwu_m_s
        The quad's linear drag coefficient, N/(m/s), and the air's velocity, m/s, world frame
        (:mod:`quadpayload.sim.plant.drag`; 0: none).

    Raises
    ------
    SingularConfigurationError
        Where M(q) is singular (cos beta = 0 or cos theta = 0).
    """
    x = _as_vector(x, N_STATES, "state")
    omega = _as_vector(omega, N_INPUTS, "omega")
    ext = _as_vector(ext_force_n, 3, "ext_force_n")
    if quad_drag_n_s_m != 0.0:
        air = _as_vector(air_nwu_m_s, 3, "air_nwu_m_s")
        ext = np.concatenate((ext, air, (float(quad_drag_n_s_m),)))
    status, qdd = kernels.checked_accelerations(x, omega, ext, plant.mixer, plant.params)
    _raise_for(status, x)
    return qdd


def state_derivative(
    plant: Plant, x: np.ndarray, omega: np.ndarray, ext_force_n: np.ndarray | None = None
) -> np.ndarray:
    """x' (16) for state x and rotor speeds omega (see :func:`accelerations`)."""
    qdd = accelerations(plant, x, omega, ext_force_n)
    dx = np.empty(N_STATES)
    dx[COORDINATES] = x[RATES]
    dx[RATES] = qdd
    return dx


def energy(plant: Plant, x: np.ndarray) -> float:
    """Total mechanical energy T + U of eq. (2), J."""
    return float(kernels.energy(_as_state(x), plant.params))


@dataclass(frozen=True)
class Hover:
    """The hanging hover equilibrium: x0 (16) and rotor speeds u0 (4, rad/s)."""

    x0: np.ndarray
    u0: np.ndarray


def hover(plant: Plant, position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Hover:
    """Hover with the payload at ``position_m``: alpha = pi/2, beta = 0, level, yaw 0.

    The rotor speeds solve mixer @ omega^2 = [0, 0, (mQ + mP) g, 0, 0, 0]. For the paper's
    symmetric frame all four are equal (omega0 = 700 rad/s).

    Raises
    ------
    ModelError
        If the airframe's rotors cannot produce a pure vertical force (no level hover).
    """
    af = plant.airframe
    target = np.array([0.0, 0.0, af.total_mass_kg * af.gravity_m_s2, 0.0, 0.0, 0.0])
    w2, *_ = np.linalg.lstsq(plant.mixer, target, rcond=None)
    residual = np.linalg.norm(plant.mixer @ w2 - target)
    if residual > 1e-9 * target[2] or np.any(w2 <= 0):
        raise ModelError(
            "the rotor geometry cannot hold the airframe level with positive rotor speeds; "
            "check CA_ROTOR{n}_PX/PY/KM/CT"
        )
    u0 = np.sqrt(w2)
    if np.allclose(u0, u0.mean(), rtol=1e-12, atol=0):
        u0 = np.full(N_INPUTS, u0.mean())
    if np.any(u0 > af.omega_max_rad_s):
        raise ModelError(
            f"hover needs {u0.max():.1f} rad/s, above QP_OMEGA_MAX = {af.omega_max_rad_s:g}"
        )
    x0 = np.zeros(N_STATES)
    x0[PAYLOAD_POSITION] = position_m
    x0[ALPHA] = np.pi / 2
    return Hover(x0, u0)


@dataclass(frozen=True)
class Linearization:
    """x' = A (x - x0) + B (u - u0) about hover (paper eq. 9)."""

    A: np.ndarray
    B: np.ndarray
    x0: np.ndarray
    u0: np.ndarray

    def to_dict(self) -> dict:
        return {
            "x0": self.x0.tolist(),
            "u0": self.u0.tolist(),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
        }


def linearize(plant: Plant) -> Linearization:
    """Linearize about the hanging hover (payload at the origin).

    The Jacobians come from the symbolic derivation evaluated at hover, so entries that are
    structurally zero are exact zeros (the paper's 1e-15 .. 1e-19 are rounding noise).
    """
    h = hover(plant)
    Jx = np.zeros((N_COORDINATES, N_STATES))
    Jw = np.zeros((N_COORDINATES, 6))
    kernels.hover_jacobians(plant.params, Jx, Jw)
    A = np.zeros((N_STATES, N_STATES))
    B = np.zeros((N_STATES, N_INPUTS))
    A[COORDINATES, RATES] = 1.0
    A[RATES, :] = Jx
    # d(wrench)/d(omega) = mixer * 2 omega0 (column-wise)
    B[RATES, :] = Jw @ (plant.mixer * (2.0 * h.u0))
    return Linearization(A, B, h.x0, h.u0)
