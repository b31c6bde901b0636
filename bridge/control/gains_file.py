"""The gains file: one synthesized gain with its bounds, certificates and provenance.

:class:`DesignResult` is what :func:`quadpayload.bridge.control.synthesis.synthesize` returns
and what ``quadpayload synth -o gains.json`` writes (format ``quadpayload-gains/1``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.control.design import (
    DesignConfig,
    DesignConfigError,
    config_from_dict,
)
from quadpayload.bridge.control.errors import GainsFileError
from quadpayload.firmware_params import atomic_write_text
from quadpayload.sim.plant.state import N_INPUTS, N_TRACKING, TRACKING_STATE_NAMES

#: The designs, by name (H2: Lemma 1; H-infinity: Lemma 2; mixed: Lemma 3; LQR baseline).
DESIGNS: tuple[str, ...] = ("h2", "hinf", "mixed", "lqr")
JSON_FORMAT = "quadpayload-gains/1"


class GainsFileIO:
    """Reading and writing a gains file, for any result with ``to_json``/``from_json``."""

    config: dict[str, Any]

    def save(self, path: str | Path) -> None:
        """Write the gains file atomically."""
        atomic_write_text(path, self.to_json() + "\n")  # type: ignore[attr-defined]

    @classmethod
    def load(cls, path: str | Path):
        """Read and validate a gains file (see ``from_json``)."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise GainsFileError(f"{path}: cannot read: {exc}") from None
        try:
            return cls.from_json(text)  # type: ignore[attr-defined]
        except GainsFileError as exc:
            raise GainsFileError(f"{path}: {exc}") from None

    def design_config(self) -> DesignConfig:
        """The configuration the gain was made with."""
        return config_from_dict(self.config) if self.config else DesignConfig()


@dataclass(frozen=True)
class DesignResult(GainsFileIO):
    """One synthesized gain with its bounds, certificates and provenance.

    Attributes
    ----------
    design
        "h2", "hinf", "mixed" or "lqr".
    K
        4 x 19 gain: ``du = K ebar`` (rad/s, model rotor order u1..u4; ebar as in
        :mod:`quadpayload.bridge.control.tracking`). The control is ``u = u_d + K ebar``.
    bounds
        LMI bounds ``{"h2": float | None, "hinf": float | None}`` (None where the design
        does not bound that norm).
    achieved
        ``{"h2": ||T_z2w||_2, "hinf": ||T_zinf w||_inf}`` of the closed loop, computed
        independently (Gramian, Hamiltonian bisection) with the configured weights.
    poles
        Closed-loop eigenvalues of ``Abar - Bu K`` (19, complex).
    airframe_hash
        :meth:`quadpayload.firmware_params.Airframe.params_hash` of the airframe designed for.
    X
        Lyapunov matrix (19 x 19, unscaled): ``(Abar - Bu K) X + X (...)' < 0``; the
        ellipsoid is {e : e' X^-1 e <= constraint_bounds["alpha"]}.
    constraint_bounds
        Exact support-function bounds over that ellipsoid: ``inputs_rad_s`` (max |du_i|),
        ``outputs`` (name -> max |zc_j|), ``alpha``, ``enforced`` (whether the LMIs imposed
        them), ``input_max_rad_s`` and ``output_max`` (the configured limits),
        ``initial_level`` (e0' X^-1 e0).
    solver
        ``name``, ``status``, ``canonicalize_s``, ``solve_s``, ``total_s``, ``cond_X``.
    gamma
        The gamma the H-infinity LMI used (None for h2/lqr).
    config
        The design configuration (plain data, see :meth:`DesignConfig.to_dict`).
    margins
        Margin certificates of the gain
        (:func:`quadpayload.bridge.control.robust.certify_margins`; ``quadpayload synth``
        writes them, for ideal rotors and no delay, the paper's model), or empty.
    """

    design: str
    K: np.ndarray
    bounds: dict[str, float | None]
    achieved: dict[str, float]
    poles: np.ndarray
    airframe_hash: str
    X: np.ndarray
    constraint_bounds: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)
    gamma: float | None = None
    config: dict[str, Any] = field(default_factory=dict)
    margins: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        """The gains file's text (JSON; complex poles as [re, im] pairs)."""
        data = {
            "format": JSON_FORMAT,
            "design": self.design,
            "K": self.K.tolist(),
            "bounds": self.bounds,
            "achieved": self.achieved,
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "airframe_hash": self.airframe_hash,
            "gamma": self.gamma,
            "solver": self.solver,
            "times_s": {k: self.solver.get(k) for k in ("canonicalize_s", "solve_s", "total_s")},
            "constraint_bounds": self.constraint_bounds,
            "X": self.X.tolist(),
            "config": self.config,
            "state_names": list(TRACKING_STATE_NAMES),
            "input_names": ["u1", "u2", "u3", "u4"],
        }
        if self.margins:
            data["margins"] = self.margins
        return json.dumps(data, indent=1)

    @classmethod
    def from_json(cls, text: str) -> DesignResult:
        """Parse and validate a gains file's text.

        Raises
        ------
        GainsFileError
            If it is not JSON, lacks a key, has an unknown design, or K is not a finite
            4 x 19 matrix (likewise X 19 x 19, poles 19 pairs).
        """
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, TypeError) as exc:
            raise GainsFileError(f"not a JSON gains file: {exc}") from None
        if not isinstance(data, dict):
            raise GainsFileError("a gains file must hold a JSON object")
        missing = [
            k
            for k in ("design", "K", "bounds", "achieved", "poles", "airframe_hash")
            if k not in data
        ]
        if missing:
            raise GainsFileError(
                f"missing key{'s' if len(missing) > 1 else ''}: {', '.join(missing)}"
            )
        design = data["design"]
        if design not in DESIGNS:
            raise GainsFileError(f"unknown design {design!r}; expected one of {', '.join(DESIGNS)}")
        K = matrix_field(data["K"], (N_INPUTS, N_TRACKING), "K")
        X = matrix_field(data.get("X", np.eye(N_TRACKING).tolist()), (N_TRACKING, N_TRACKING), "X")
        poles_raw = matrix_field(data["poles"], (N_TRACKING, 2), "poles")
        bounds = _norm_dict(data["bounds"], "bounds", allow_none=True)
        achieved = _norm_dict(data["achieved"], "achieved", allow_none=False)
        if not isinstance(data["airframe_hash"], str):
            raise GainsFileError("airframe_hash must be a string")
        gamma = data.get("gamma")
        if gamma is not None and not (isinstance(gamma, int | float) and math.isfinite(gamma)):
            raise GainsFileError("gamma must be a finite number or null")
        config = checked_config(data.get("config", {}))
        margins = data.get("margins", {})
        if not isinstance(margins, dict):
            raise GainsFileError("margins must be an object")
        return cls(
            design=design,
            K=K,
            bounds=bounds,
            achieved=achieved,
            poles=poles_raw[:, 0] + 1j * poles_raw[:, 1],
            airframe_hash=data["airframe_hash"],
            X=X,
            constraint_bounds=dict(data.get("constraint_bounds", {})),
            solver=dict(data.get("solver", {})),
            gamma=None if gamma is None else float(gamma),
            config=config,
            margins=margins,
        )


def matrix_field(value: Any, shape: tuple[int, int], name: str) -> np.ndarray:
    """``value`` as a finite float matrix of ``shape``, else :class:`GainsFileError`."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise GainsFileError(f"{name} must be a numeric matrix of shape {shape}") from None
    if arr.shape != shape:
        raise GainsFileError(
            f"{name} must have shape {shape[0]}x{shape[1]}, got "
            f"{'x'.join(map(str, arr.shape)) or 'a scalar'}"
        )
    if not np.all(np.isfinite(arr)):
        raise GainsFileError(f"{name} contains NaN or inf")
    return arr


def checked_config(config: Any) -> dict[str, Any]:
    """A gains file's ``config`` block, refused unless it is a valid design configuration."""
    if config:
        try:
            config_from_dict(config)
        except DesignConfigError as exc:
            raise GainsFileError(f"config: {exc}") from None
    return config


def _norm_dict(value: Any, name: str, *, allow_none: bool) -> dict[str, float | None]:
    if not isinstance(value, dict) or set(value) != {"h2", "hinf"}:
        raise GainsFileError(f"{name} must be an object with keys h2 and hinf")
    out: dict[str, float | None] = {}
    for k, v in value.items():
        if v is None and allow_none:
            out[k] = None
        elif isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            out[k] = float(v)
        else:
            raise GainsFileError(
                f"{name}.{k} must be a finite number{' or null' if allow_none else ''}, got {v!r}"
            )
    return out
