"""The extended tracking model of the paper's eq. (10), as pure functions.

The 19-state error is ``ebar = [x_d - x (16, paper order); integral of (x_dP - x_P) (3)]``.
With the linearization x' = A x + B u (deviations from hover), a feasible reference
x_d' = A x_d + B u_d, and the control ``u = u_d + du + w`` (``w`` = input noise u_n)::

    ebar' = Abar ebar - Bu du - Bw w,   Abar = [[A, 0], [F, 0]],   Bu = Bw = [B; 0]

with F the 3 x 16 selector of the payload position errors. The paper writes ``+ Bu du``;
with its own ``e = x_d - x`` the sign is minus (PAPER_NOTES.md). The external convention is
kept: ``du = K ebar``, so the closed loop is ``ebar' = (Abar - Bu K) ebar - Bw w``. The sign of
``w`` does not change any norm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadpayload.bridge.control.design import Constraints, Weights
from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.state import (
    N_INPUTS,
    N_INTEGRALS,
    N_TRACKING,
    PAYLOAD_POSITION,
    TRACKING_STATE_NAMES,
)


@dataclass(frozen=True)
class ExtendedModel:
    """Matrices of eq. (10) for one airframe.

    Attributes
    ----------
    Abar
        19 x 19 error dynamics.
    Bu
        19 x 4: effect of the rotor-speed correction du (rad/s); enters with a minus sign.
    Bw
        19 x 4: effect of the input noise w (rad/s).
    u0
        Hover rotor speeds, rad/s (model order).
    """

    Abar: np.ndarray
    Bu: np.ndarray
    Bw: np.ndarray
    u0: np.ndarray


@dataclass(frozen=True)
class Output:
    """A performance or constraint output ``z = C ebar + D du``."""

    C: np.ndarray
    D: np.ndarray
    names: tuple[str, ...]


def extended_model(airframe: Airframe) -> ExtendedModel:
    """Linearize the airframe at hover and build Abar, Bu, Bw of eq. (10)."""
    from quadpayload.sim.plant.model import Plant, linearize

    lin = linearize(Plant.from_airframe(airframe))
    return extended_from_linear(lin.A, lin.B, lin.u0, PAYLOAD_POSITION)


def extended_from_linear(
    A: np.ndarray, B: np.ndarray, u0: np.ndarray, position_index=PAYLOAD_POSITION
) -> ExtendedModel:
    """Eq. (10) from a 16-state linearization (A 16x16, B 16x4)."""
    n = A.shape[0]
    F = np.zeros((N_INTEGRALS, n))
    F[range(N_INTEGRALS), list(position_index)] = 1.0
    Abar = np.zeros((n + N_INTEGRALS, n + N_INTEGRALS))
    Abar[:n, :n] = A
    Abar[n:, :n] = F
    Bbar = np.vstack([B, np.zeros((N_INTEGRALS, B.shape[1]))])
    return ExtendedModel(Abar, Bbar, Bbar.copy(), np.asarray(u0, dtype=float))


def weighted_output(weights: Weights) -> Output:
    """``z = [diag(w_state) ebar; diag(w_input) du]``, rows of zero weight dropped."""
    ws = weights.state_vector()
    wu = weights.input_vector()
    rows_x = np.flatnonzero(ws)
    rows_u = np.flatnonzero(wu)
    C = np.zeros((rows_x.size + rows_u.size, N_TRACKING))
    D = np.zeros((rows_x.size + rows_u.size, N_INPUTS))
    C[np.arange(rows_x.size), rows_x] = ws[rows_x]
    D[rows_x.size + np.arange(rows_u.size), rows_u] = wu[rows_u]
    names = tuple(TRACKING_STATE_NAMES[i] for i in rows_x) + tuple(f"du{i + 1}" for i in rows_u)
    return Output(C, D, names)


def constraint_output(constraints: Constraints) -> Output:
    """``zc``: the constrained states, one row each (bounds in ``constraints.outputs``)."""
    names = tuple(constraints.outputs)
    C = np.zeros((len(names), N_TRACKING))
    for row, name in enumerate(names):
        C[row, TRACKING_STATE_NAMES.index(name)] = 1.0
    return Output(C, np.zeros((len(names), N_INPUTS)), names)


def closed_loop(model: ExtendedModel, K: np.ndarray) -> np.ndarray:
    """Closed-loop matrix ``Abar - Bu K`` for ``du = K ebar``."""
    return model.Abar - model.Bu @ np.asarray(K, dtype=float)


def closed_loop_output(out: Output, K: np.ndarray) -> np.ndarray:
    """Closed-loop output matrix ``C + D K`` (``z = (C + D K) ebar``)."""
    return out.C + out.D @ np.asarray(K, dtype=float)


def step_initial_error(
    target_m: tuple[float, float, float], start_m: tuple[float, float, float] = (0, 0, 0)
) -> np.ndarray:
    """Extended initial error of a payload position step (hover to hover)."""
    e0 = np.zeros(N_TRACKING)
    e0[PAYLOAD_POSITION] = np.subtract(target_m, start_m)
    return e0
