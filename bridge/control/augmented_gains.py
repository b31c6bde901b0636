"""The gains file of a design on the augmented model (:mod:`quadpayload.bridge.control.robust`).

``format: "quadpayload-gains-augmented/1"``: the gain K (4 x n) in the order of
``model.state_order``, the model it was designed on, its LMI bounds, achieved norms, margin
certificates and, for a robust design, the box and each vertex's norms (docs/synthesis.md,
"Gains files"). :func:`load_gains` reads either kind of gains file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.control.errors import GainsFileError
from quadpayload.bridge.control.gains_file import GainsFileIO, checked_config, matrix_field
from quadpayload.bridge.control.uncertainty import Augmentation
from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.plant.state import N_INPUTS

JSON_FORMAT = "quadpayload-gains-augmented/1"
DESIGN_NAMES = ("h2", "hinf", "mixed", "lqr")


# ------------------------------------------------------------------------------ result


@dataclass(frozen=True)
class AugmentedResult(GainsFileIO):
    """A gain designed on an augmented model (and possibly over a box), with certificates.

    Attributes
    ----------
    design
        "h2", "hinf", "mixed" or "lqr".
    K
        4 x n gain, ``du = K x`` with x in the order of ``model["state_order"]``.
    model
        The augmentation (``rotor_lag_s``, ``delay_s``, ``control_rate_hz``,
        ``model_delay_s``, ``state_order``).
    bounds
        LMI bounds (``h2``, ``hinf``; None where not bounded): they hold at every vertex.
    achieved
        Norms at the nominal plant (the box's centre in mass and cable, the model's tau).
    robust
        None for a nominal design; else ``box`` and ``vertices`` (parameters, achieved
        norms, spectral abscissa of each).
    margins
        The margin certificates (:func:`certify_margins`).
    """

    design: str
    K: np.ndarray
    model: dict[str, Any]
    bounds: dict[str, float | None]
    achieved: dict[str, float]
    poles: np.ndarray
    airframe_hash: str
    X: np.ndarray
    margins: dict[str, Any]
    robust: dict[str, Any] | None = None
    constraint_bounds: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)
    gamma: float | None = None
    config: dict[str, Any] = field(default_factory=dict)
    name: str | None = None

    @property
    def augmentation(self) -> Augmentation:
        m = self.model
        return Augmentation(m["rotor_lag_s"], m["delay_s"], m["control_rate_hz"])

    def to_json(self) -> str:
        data = {
            "format": JSON_FORMAT,
            "design": self.design,
            "name": self.name or self.design,
            "K": self.K.tolist(),
            "model": self.model,
            "bounds": self.bounds,
            "achieved": self.achieved,
            "margins": self.margins,
            "robust": self.robust,
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "airframe_hash": self.airframe_hash,
            "gamma": self.gamma,
            "solver": self.solver,
            "constraint_bounds": self.constraint_bounds,
            "X": self.X.tolist(),
            "config": self.config,
            "state_names": list(self.model["state_order"]),
            "input_names": ["u1", "u2", "u3", "u4"],
        }
        return json.dumps(data, indent=1, allow_nan=False, default=_json_default)

    @classmethod
    def from_json(cls, text: str) -> AugmentedResult:
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, TypeError) as exc:
            raise GainsFileError(f"not a JSON gains file: {exc}") from None
        if not isinstance(data, dict) or data.get("format") != JSON_FORMAT:
            raise GainsFileError(f"not an augmented gains file (format {JSON_FORMAT})")
        for k in ("design", "K", "model", "bounds", "achieved", "margins", "airframe_hash"):
            if k not in data:
                raise GainsFileError(f"missing key: {k}")
        model = data["model"]
        try:
            aug = Augmentation(model["rotor_lag_s"], model["delay_s"], model["control_rate_hz"])
        except (KeyError, TypeError, QuadPayloadError) as exc:
            raise GainsFileError(f"model: {exc}") from None
        names = aug.state_names()
        if list(model.get("state_order", [])) != list(names):
            raise GainsFileError("model.state_order does not match the augmentation")
        n = len(names)
        if data["design"] not in DESIGN_NAMES:
            raise GainsFileError(f"unknown design {data['design']!r}")
        K = matrix_field(data["K"], (N_INPUTS, n), "K")
        X = matrix_field(data.get("X", np.eye(n).tolist()), (n, n), "X")
        poles = np.array(data.get("poles", []), dtype=float).reshape(-1, 2)
        config = checked_config(data.get("config", {}))
        return cls(
            design=data["design"],
            K=K,
            model=dict(model),
            bounds=dict(data["bounds"]),
            achieved=dict(data["achieved"]),
            poles=poles[:, 0] + 1j * poles[:, 1],
            airframe_hash=str(data["airframe_hash"]),
            X=X,
            margins=dict(data["margins"]),
            robust=data.get("robust"),
            constraint_bounds=dict(data.get("constraint_bounds", {})),
            solver=dict(data.get("solver", {})),
            gamma=data.get("gamma"),
            config=config,
            name=str(data.get("name") or data["design"]),
        )


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def load_gains(path: str | Path):
    """A gains file of either kind: :class:`.synthesis.DesignResult` (the paper's 4 x 19
    gains) or :class:`AugmentedResult`."""
    from quadpayload.bridge.control.gains_file import DesignResult

    p = Path(path)
    try:
        head = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise GainsFileError(f"{p}: cannot read: {exc}") from None
    if isinstance(head, dict) and head.get("format") == JSON_FORMAT:
        return AugmentedResult.load(p)
    return DesignResult.load(p)
