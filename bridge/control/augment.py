"""The design model augmented with rotor lag and loop delay, as pure functions.

The paper designs on ``ebar' = Abar ebar - Bu du`` with ideal rotors: the commanded speed
is the speed. A real rotor follows its command with a first-order lag, and the command
reaches it late (the loop delay from sensing to command, plus half a control period for the
zero-order hold). This module appends those dynamics to the 19-state tracking model of
:mod:`.tracking`, keeping its error convention ("desired minus actual"):

- **rotor errors** ``e_w = u_d - omega`` (4, rad/s): the plant sees the rotor speeds, so
  ``ebar' = Abar ebar + Bu e_w``; the rotors obey ``omega' = (omega_c - omega) / tau``
  with the delayed command ``omega_c = u_d + du_h``, so ``e_w' = -(e_w + du_h) / tau``.
- **delay states** ``xi`` (4, rad/s): the delayed command deviation ``du_h`` is the
  first-order Pade approximant of ``exp(-s h)`` applied to ``du``,
  ``(1 - s h / 2) / (1 + s h / 2) = -1 + 2 (2 / h) / (s + 2 / h)``, so
  ``xi' = (2 / h) (du - xi)`` and ``du_h = 2 xi - du``.

In the standard form ``x' = A x + B1 w + B2 du`` (``w`` the input noise on the rotor speeds,
entering as in eq. (10), ``B1 = [Bw; 0; 0]``)::

    A = [[Abar,  Bu,        0      ],      B2 = [[0      ],
         [0,    -I / tau,  -2 I / tau],          [I / tau],
         [0,     0,        -2 I / h ]]           [2 I / h]]

and the gain ``du = K x`` (4 x (19 + 4 + 4)) is used exactly as the paper's
``du = K ebar`` (``K = R X^-1`` of the LMIs, ``B2`` taking the place of ``-Bu``). Without a
rotor lag the rotor states are dropped (``du`` drives the plant through the delay
directly); without a delay the delay states are dropped. ``A`` and ``B2`` are affine in
``1 / tau``, so a polytope over ``1 / tau`` covers every rotor time constant between its
vertices (:mod:`.robust`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadpayload.bridge.control.design import Augmentation
from quadpayload.bridge.control.tracking import ExtendedModel, Output
from quadpayload.sim.plant.state import N_INPUTS, N_TRACKING

__all__ = ["Augmentation", "AugmentedModel", "augment", "pad_output"]


@dataclass(frozen=True)
class AugmentedModel:
    """``x' = A x + B1 w + B2 du`` of the augmented error (standard sign, ``du = K x``).

    Attributes
    ----------
    A, B1, B2
        Matrices (n x n, n x 4, n x 4).
    base
        The 19-state model it was made from.
    augmentation
        The augmentation.
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    base: ExtendedModel
    augmentation: Augmentation

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.augmentation.state_names()

    def closed_loop(self, K: np.ndarray) -> np.ndarray:
        """``A + B2 K`` for ``du = K x``."""
        return self.A + self.B2 @ np.asarray(K, dtype=float)


def augment(model: ExtendedModel, aug: Augmentation) -> AugmentedModel:
    """Append rotor-lag and delay states to the 19-state model (see the module docstring)."""
    Bu = model.Bu
    n_r = N_INPUTS if aug.has_rotors else 0
    n_d = N_INPUTS if aug.has_delay else 0
    n = N_TRACKING + n_r + n_d
    A = np.zeros((n, n))
    B2 = np.zeros((n, N_INPUTS))
    A[:N_TRACKING, :N_TRACKING] = model.Abar
    eye = np.eye(N_INPUTS)
    r0, d0 = N_TRACKING, N_TRACKING + n_r
    # The delayed command deviation du_h enters the rows that it drives with gain G: the
    # rotor errors (e_w' = -(e_w + du_h) / tau) or, without rotors, ebar' = ... - Bu du_h.
    if aug.has_rotors:
        inv_tau = 1.0 / aug.rotor_lag_s
        A[:N_TRACKING, r0 : r0 + n_r] = Bu
        A[r0 : r0 + n_r, r0 : r0 + n_r] = -inv_tau * eye
        rows, G = slice(r0, r0 + n_r), -inv_tau * eye
    else:
        rows, G = slice(0, N_TRACKING), -Bu
    if aug.has_delay:
        c = 2.0 / aug.model_delay_s
        A[d0 : d0 + n_d, d0 : d0 + n_d] = -c * eye
        B2[d0 : d0 + n_d] = c * eye
        A[rows, d0 : d0 + n_d] = 2.0 * G  # du_h = 2 xi - du
        B2[rows] = -G
    else:
        B2[rows] = G
    B1 = np.zeros((n, N_INPUTS))
    B1[:N_TRACKING] = model.Bw
    return AugmentedModel(A, B1, B2, model, aug)


def pad_output(out: Output, n: int) -> Output:
    """The same output on an augmented state (zero weight on the added states)."""
    C = np.zeros((out.C.shape[0], n))
    C[:, : out.C.shape[1]] = out.C
    return Output(C, out.D, out.names)
