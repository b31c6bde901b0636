"""The airframe as the physics sees it: a frozen, validated dataclass built from parameters."""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from quadpayload.firmware_params.errors import ParamFileError
from quadpayload.firmware_params.paramfile import ParamSet, read_params
from quadpayload.firmware_params.schema import PHYSICS_PARAMS
from quadpayload.firmware_params.validate import check_positive

#: Path of the shipped airframe that reproduces the paper.
DEFAULT_PARAMS_PATH = Path(__file__).with_name("quad_plus_paper.params")


@dataclass(frozen=True)
class Rotor:
    """One rotor, as PX4's control allocation describes it.

    Attributes
    ----------
    position_frd_m
        Rotor hub position in the FRD body frame, m.
    moment_ratio_m
        PX4 ``CA_ROTOR{n}_KM``: yaw moment (FRD) / thrust, m; positive for a CCW rotor.
    thrust_coef_n
        PX4 ``CA_ROTOR{n}_CT``: thrust at full command u = 1, N.
    """

    position_frd_m: tuple[float, float, float]
    moment_ratio_m: float
    thrust_coef_n: float


@dataclass(frozen=True)
class Airframe:
    """Physical description of quadcopter, cable and payload (SI units).

    ``rotors`` are in PX4 motor order (motor 1 = ``CA_ROTOR0``). The plant model uses its own
    rotor order, :attr:`model_order`: the rotors sorted by azimuth in the FLU body frame,
    starting at the front and turning left, which for a '+' frame is the paper's
    (front, left, rear, right).
    """

    quad_mass_kg: float
    payload_mass_kg: float
    cable_length_m: float
    gravity_m_s2: float
    inertia_kg_m2: tuple[float, float, float]
    omega_max_rad_s: float
    rotors: tuple[Rotor, ...]

    def __post_init__(self) -> None:
        checks = {
            "quad_mass_kg": self.quad_mass_kg,
            "payload_mass_kg": self.payload_mass_kg,
            "cable_length_m": self.cable_length_m,
            "gravity_m_s2": self.gravity_m_s2,
            "omega_max_rad_s": self.omega_max_rad_s,
        }
        for name, value in checks.items():
            check_positive(name, value, ParamFileError)
        for i, value in enumerate(self.inertia_kg_m2):
            check_positive(f"inertia_kg_m2[{i}]", value, ParamFileError)
        if len(self.rotors) != 4:
            raise ParamFileError(f"the payload model needs 4 rotors, got {len(self.rotors)}")
        for n, rotor in enumerate(self.rotors):
            px, py, _ = rotor.position_frd_m
            if math.hypot(px, py) < 1e-3:
                raise ParamFileError(
                    "rotor lies on the body z axis; it must sit on an arm",
                    name=f"CA_ROTOR{n}_PX",
                )
        azimuths = [self._azimuth(r) for r in self.rotors]
        if len({round(a, 6) for a in azimuths}) != len(azimuths):
            raise ParamFileError("two rotors share an azimuth; check CA_ROTOR{n}_PX/PY")

    @staticmethod
    def _azimuth(rotor: Rotor) -> float:
        px, py_frd, _ = rotor.position_frd_m
        return math.atan2(-py_frd, px) % (2.0 * math.pi)  # FLU azimuth, front = 0, left = pi/2

    @cached_property
    def model_order(self) -> tuple[int, ...]:
        """PX4 motor index (0-based) of each model rotor 1..4 (paper order for a '+' frame)."""
        return tuple(sorted(range(4), key=lambda n: self._azimuth(self.rotors[n])))

    @property
    def total_mass_kg(self) -> float:
        return self.quad_mass_kg + self.payload_mass_kg

    @cached_property
    def kf(self) -> np.ndarray:
        """Thrust coefficient kF of each model rotor, N s^2 (thrust = kF omega^2)."""
        w2 = self.omega_max_rad_s**2
        return np.array([self.rotors[n].thrust_coef_n / w2 for n in self.model_order])

    @cached_property
    def hover_speed_rad_s(self) -> float:
        """Rotor speed at which the four rotors carry quad and payload (equal speeds)."""
        return math.sqrt(self.total_mass_kg * self.gravity_m_s2 / float(np.sum(self.kf)))

    @cached_property
    def mixer(self) -> np.ndarray:
        """Body wrench per squared rotor speed, 6 x 4, model rotor order.

        Column i is ``[force; torque]`` (FLU body frame, about the quad's centre) of model
        rotor i per unit omega_i^2. Following the paper (eq. 4), each rotor exerts its thrust
        kF omega^2 along body z and a horizontal force kM omega^2 at its hub, tangent to the
        arm, whose moment about the centre is the rotor's yaw moment ``-KM * thrust`` (FLU).
        """
        cols = []
        for n in self.model_order:
            r = self.rotors[n]
            p = np.array([r.position_frd_m[0], -r.position_frd_m[1], -r.position_frd_m[2]])
            kf = r.thrust_coef_n / self.omega_max_rad_s**2
            arm = math.hypot(p[0], p[1])
            tangent = np.array([-p[1], p[0], 0.0]) / arm  # e3 x (unit arm), CCW seen from above
            # Horizontal force c * tangent with moment about z: arm * c = -KM * kf.
            c = -r.moment_ratio_m * kf / arm
            force = np.array([0.0, 0.0, kf]) + c * tangent
            torque = np.cross(p, force)
            cols.append(np.concatenate([force, torque]))
        return np.array(cols).T

    def params_hash(self) -> str:
        """SHA-256 of the physics values, so gains can be matched to the airframe they fit."""
        text = repr(
            (
                self.quad_mass_kg,
                self.payload_mass_kg,
                self.cable_length_m,
                self.gravity_m_s2,
                self.inertia_kg_m2,
                self.omega_max_rad_s,
                self.rotors,
            )
        )
        return hashlib.sha256(text.encode()).hexdigest()

    @classmethod
    def from_params(cls, params: ParamSet) -> Airframe:
        """Build the airframe from a validated parameter set."""
        missing = [n for n in PHYSICS_PARAMS if n not in params]
        if missing:
            raise ParamFileError(f"missing {', '.join(missing)}", path=params.source)
        rotors = tuple(
            Rotor(
                (params[f"CA_ROTOR{n}_PX"], params[f"CA_ROTOR{n}_PY"], params[f"CA_ROTOR{n}_PZ"]),
                params[f"CA_ROTOR{n}_KM"],
                params[f"CA_ROTOR{n}_CT"],
            )
            for n in range(int(params["CA_ROTOR_COUNT"]))
        )
        try:
            return cls(
                quad_mass_kg=params["QP_MASS_QUAD"],
                payload_mass_kg=params["QP_MASS_PAY"],
                cable_length_m=params["QP_CABLE_LEN"],
                gravity_m_s2=params["QP_GRAVITY"],
                inertia_kg_m2=(params["QP_IXX"], params["QP_IYY"], params["QP_IZZ"]),
                omega_max_rad_s=params["QP_OMEGA_MAX"],
                rotors=rotors,
            )
        except ParamFileError as exc:
            raise ParamFileError(exc.message, path=params.source, name=exc.name) from None

    @classmethod
    def from_file(cls, path: str | Path = DEFAULT_PARAMS_PATH) -> Airframe:
        """Read a ``.params`` file and build the airframe from it."""
        return cls.from_params(read_params(path).params)

    @classmethod
    def paper(cls) -> Airframe:
        """The paper's airframe (the shipped default file)."""
        return cls.from_file(DEFAULT_PARAMS_PATH)
