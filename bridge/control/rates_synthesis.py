"""Synthesis and certificates of the rates design (body-rate setpoints + thrust).

:func:`synthesize_rates` runs the existing :func:`~bridge.control.synthesis.synthesize` (H2,
H-infinity with constraints, mixed, LQR) on the rates plant's 19-state design model
(:func:`~bridge.control.rate_plant.design_model`), then certifies the gain on the **full**
model with PX4's rate loop inside (:func:`certify_rates`): the closed loop must be Hurwitz
and every setpoint input must keep a return difference ``min |1 + L_i(jw)|`` of at least
:data:`MIN_RETURN_DIFFERENCE` with the other loops closed (so gain margins of at least
[1 / (1 + m), 1 / (1 - m)] and a phase margin of at least 2 asin(m / 2)); the full-model H2
and H-infinity norms with the design's weights are recorded next to the design model's.

The gains file (``quadpayload-rates-gains/1``) holds the design result as
:class:`~bridge.control.synthesis.DesignResult` writes it, the rate-loop parameters and rotor
lag it was made for, and the certificate; loading re-checks the certificate.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.control.certificates import h2_norm, hinf_norm, spectral_abscissa
from quadpayload.bridge.control.design import DesignConfig, load_design_config
from quadpayload.bridge.control.errors import CertificateFailedError, GainsFileError
from quadpayload.bridge.control.gains_file import DesignResult
from quadpayload.bridge.control.rate_plant import (
    INPUT_NAMES,
    THRUST_UNIT,
    design_model,
    extend_full,
    loop_margins,
    rate_loop_model,
)
from quadpayload.bridge.control.synthesis import synthesize
from quadpayload.bridge.control.tracking import weighted_output
from quadpayload.firmware_params import (
    Airframe,
    QuadPayloadError,
    RateLoopParams,
    atomic_write_text,
)

JSON_FORMAT = "quadpayload-rates-gains/1"
#: Every setpoint input must keep min |1 + L_i| at least this (disk-like margin).
MIN_RETURN_DIFFERENCE = 0.5
#: Rotor lag assumed when none is given, s (a small quad's ESC and motor).
DEFAULT_MOTOR_TAU_S = 0.02
#: The shipped rates design configuration.
RATES_DESIGN_PATH = Path(__file__).with_name("designs") / "rates.toml"


def load_rates_config(path: str | Path | None = None) -> DesignConfig:
    """The rates design configuration (default: ``designs/rates.toml``)."""
    return load_design_config(path if path is not None else RATES_DESIGN_PATH)


@dataclass(frozen=True)
class RatesDesign:
    """A certified rates design.

    Attributes
    ----------
    result
        The synthesis result on the design model: K (4 x 19) in design units
        ``[p, q, r (rad/s), T / THRUST_UNIT]`` per unit of ebar.
    rates
        The rate-loop parameters designed for.
    motor_tau_s
        The rotor lag designed for, s.
    hover_thrust
        Normalized collective thrust at hover.
    rate_tau_s
        Equivalent first-order time constants of the roll, pitch and yaw rate loops, s.
    certificate
        ``abscissa`` (full closed loop), ``achieved`` (full-model H2 / H-infinity),
        ``margins`` (per input: gain margins, phase margin, min return difference).
    """

    result: DesignResult
    rates: RateLoopParams
    motor_tau_s: float
    hover_thrust: float
    rate_tau_s: tuple[float, float, float]
    certificate: dict[str, Any] = field(default_factory=dict)

    @property
    def design(self) -> str:
        return self.result.design

    def to_json(self) -> str:
        data = {
            "format": JSON_FORMAT,
            "plant": "rates",
            "input_names": list(INPUT_NAMES),
            "thrust_unit": THRUST_UNIT,
            "rates": asdict(self.rates),
            "motor_tau_s": self.motor_tau_s,
            "hover_thrust": self.hover_thrust,
            "rate_tau_s": list(self.rate_tau_s),
            "certificate": _jsonable(self.certificate),
            "design_result": json.loads(self.result.to_json()),
        }
        return json.dumps(data, indent=1)

    def save(self, path: str | Path) -> None:
        atomic_write_text(path, self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | Path, airframe: Airframe) -> RatesDesign:
        """Read a rates gains file and re-certify it for ``airframe``.

        Raises
        ------
        GainsFileError
            Unreadable, malformed, another format, or for another airframe.
        CertificateFailedError
            The gain no longer passes the certificate.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise GainsFileError(f"{path}: not a readable JSON gains file: {exc}") from None
        if not isinstance(data, dict) or data.get("format") != JSON_FORMAT:
            raise GainsFileError(f"{path}: not a rates gains file (format {JSON_FORMAT})")
        try:
            result = DesignResult.from_json(json.dumps(data["design_result"]))
            rates = RateLoopParams(**{k: tuple(v) if isinstance(v, list) else v
                                      for k, v in data["rates"].items()})  # fmt: skip
            tau = float(data["motor_tau_s"])
        except (KeyError, TypeError, ValueError, QuadPayloadError) as exc:
            raise GainsFileError(f"{path}: {exc}") from None
        if result.airframe_hash != airframe.params_hash():
            raise GainsFileError(f"{path}: the gains were made for another airframe")
        return certified(result, airframe, rates, tau)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, np.floating):
        return _jsonable(float(value))
    return value


def certify_rates(
    result: DesignResult,
    airframe: Airframe,
    rates: RateLoopParams,
    motor_tau_s: float,
    config: DesignConfig | None = None,
) -> dict[str, Any]:
    """Check a rates gain on the full model (module docstring); return the certificate.

    Raises
    ------
    CertificateFailedError
        Closed loop not Hurwitz, or an input's return difference below the minimum.
    """
    cfg = config if config is not None else result.design_config()
    full = rate_loop_model(airframe, rates, motor_tau_s)
    Abar, Bbar, Csel = extend_full(full)
    KC = result.K @ Csel
    Acl = Abar - Bbar @ KC
    abscissa = spectral_abscissa(Acl)
    if not abscissa < 0:
        raise CertificateFailedError(
            f"{result.design} rates gain: the closed loop with PX4's rate loop is not stable "
            f"(spectral abscissa {abscissa:.3g} 1/s); re-synthesize with slower weights"
        )
    margins = loop_margins(Abar, Bbar, KC)
    for name, m in zip(INPUT_NAMES, margins, strict=True):
        if m["min_return_difference"] < MIN_RETURN_DIFFERENCE:
            raise CertificateFailedError(
                f"{result.design} rates gain: input {name} keeps min |1 + L| = "
                f"{m['min_return_difference']:.3f} < {MIN_RETURN_DIFFERENCE} with PX4's rate "
                "loop inside; re-synthesize with a larger input weight"
            )
    achieved = {}
    for norm, weights, fn in (("h2", cfg.h2, h2_norm), ("hinf", cfg.hinf, hinf_norm)):
        out = weighted_output(weights)
        achieved[norm] = float(fn(Acl, Bbar, out.C @ Csel + out.D @ KC))
    return {
        "abscissa": abscissa,
        "achieved": achieved,
        "margins": dict(zip(INPUT_NAMES, margins, strict=True)),
        "min_return_difference": MIN_RETURN_DIFFERENCE,
    }


def certified(
    result: DesignResult, airframe: Airframe, rates: RateLoopParams, motor_tau_s: float
) -> RatesDesign:
    """Wrap a design result as a :class:`RatesDesign` after certifying it."""
    cert = certify_rates(result, airframe, rates, motor_tau_s)
    full = rate_loop_model(airframe, rates, motor_tau_s)
    return RatesDesign(result, rates, float(motor_tau_s), full.hover_thrust,
                       tuple(float(t) for t in full.rate_time_constants_s()), cert)  # fmt: skip


def synthesize_rates(
    design: str,
    airframe: Airframe,
    rates: RateLoopParams | None = None,
    motor_tau_s: float = DEFAULT_MOTOR_TAU_S,
    config: DesignConfig | None = None,
    **kwargs: Any,
) -> RatesDesign:
    """Design on the rates plant with :func:`synthesize` and certify on the full model.

    ``kwargs`` go to :func:`synthesize` (gamma, min_gamma, solver, ...).
    """
    rates = rates if rates is not None else RateLoopParams()
    cfg = config if config is not None else load_rates_config()
    full = rate_loop_model(airframe, rates, motor_tau_s)
    result = synthesize(design, airframe, cfg, model=design_model(full), **kwargs)
    cert = certify_rates(result, airframe, rates, motor_tau_s, cfg)
    return RatesDesign(result, rates, float(motor_tau_s), full.hover_thrust,
                       tuple(float(t) for t in full.rate_time_constants_s()), cert)  # fmt: skip
