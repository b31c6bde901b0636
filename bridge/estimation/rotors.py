"""The rotor speeds the filter predicts with: ESC-measured where known, else commanded.

From each ESC sample on, the speed follows the commands through the first-order lag
omega' = (omega_cmd - omega) / tau, exactly (commands are held between updates); with no ESC
telemetry, from the first command on. A command takes effect at the instant the bridge
expects it to apply. (Interpolating between ESC samples instead would miss the commands'
steps in between: ESC_STATUS comes at 50 Hz, commands at 250 Hz.)

The speed at every command instant is kept (and recomputed when an ESC sample arrives that
precedes it), so a query costs two bisections and one exponential.
"""

from __future__ import annotations

import bisect
import math

import numpy as np


def _floats(values: object) -> tuple[float, ...]:
    """``values`` as a tuple of Python floats (an array's ``tolist`` is the cheap way)."""
    if isinstance(values, np.ndarray):
        return tuple(values.astype(float, copy=False).ravel().tolist())
    return tuple(float(v) for v in values)


class RotorSpeeds:
    """History of commanded and measured rotor speeds (model rotor order, rad/s).

    Parameters
    ----------
    initial_rad_s
        The speed assumed before any command or measurement (e.g. hover).
    lag_s
        First-order time constant of the rotors, s (0: speeds equal the command at once).
    history_s
        Entries older than this behind the newest are forgotten, s.
    esc_weight
        How much of an ESC sample's difference from the lag model is believed (1: all of it;
        less smooths the ESCs' rpm noise, the model carrying the rest).
    """

    def __init__(self, initial_rad_s: np.ndarray, lag_s: float = 0.0, history_s: float = 1.0,
                 esc_weight: float = 1.0):  # fmt: skip
        self.lag_s = float(lag_s)
        self.esc_weight = float(esc_weight)
        self.history_s = float(history_s)
        self._initial = tuple(float(v) for v in initial_rad_s)
        self._cmd_t: list[float] = []
        self._cmd: list[np.ndarray] = []
        self._cmd_w: list[np.ndarray] = []  # speed at each command's instant
        self._esc_t: list[float] = []
        self._esc: list[np.ndarray] = []

    @property
    def has_measurements(self) -> bool:
        return bool(self._esc_t)

    def command(self, t_s: float, omega_rad_s: np.ndarray) -> None:
        """A command that applies from ``t_s`` on (a time before the previous one is moved
        up to it: commands apply in the order they are sent)."""
        t_s = float(t_s)
        if self._cmd_t and t_s < self._cmd_t[-1]:
            t_s = self._cmd_t[-1]
        w = self._propagate_tuple(t_s)
        self._cmd_t.append(t_s)
        self._cmd.append(_floats(omega_rad_s))
        self._cmd_w.append(w)
        self._prune()

    def measured(self, t_s: float, omega_rad_s: np.ndarray) -> bool:
        """An ESC measurement sampled at ``t_s``; an out-of-order one is ignored (False)."""
        t_s = float(t_s)
        if self._esc_t and t_s <= self._esc_t[-1]:
            return False
        measured = _floats(omega_rad_s)
        if self.esc_weight < 1.0 and (self._esc_t or self._cmd_t):
            model = self._propagate_tuple(t_s)
            a = self.esc_weight
            measured = tuple(m + a * (v - m) for m, v in zip(model, measured, strict=True))
        self._esc_t.append(t_s)
        self._esc.append(measured)
        # Commands after this sample start from the measured speed.
        for i in range(bisect.bisect_right(self._cmd_t, t_s), len(self._cmd_t)):
            self._cmd_w[i] = self._propagate_tuple(self._cmd_t[i], before=i)
        self._prune()
        return True

    def _prune(self) -> None:
        for ts, lists in ((self._cmd_t, (self._cmd, self._cmd_w)), (self._esc_t, (self._esc,))):
            if not ts:
                continue
            cut = bisect.bisect_left(ts, ts[-1] - self.history_s)
            if cut > 1:
                del ts[: cut - 1]
                for v in lists:
                    del v[: cut - 1]

    def _propagate_tuple(self, t_s: float, before: int | None = None) -> tuple[float, ...]:
        """Lag-model speed at t_s from the newest known instant before it (a command among
        the first ``before`` ones, or an ESC sample, whichever is later)."""
        # Tuples of Python floats: numpy's per-call overhead on 4-vectors costs more than the
        # arithmetic.
        cmd_t = self._cmd_t
        n = bisect.bisect_right(cmd_t, t_s) if before is None else before
        while n > 0 and cmd_t[n - 1] > t_s:
            n -= 1
        esc_t = self._esc_t
        j = bisect.bisect_right(esc_t, t_s) - 1 if esc_t else -1
        t_c = cmd_t[n - 1] if n > 0 else -math.inf
        if j >= 0 and esc_t[j] >= t_c:
            t0, w0 = esc_t[j], self._esc[j]
        elif n > 0:
            t0, w0 = t_c, self._cmd_w[n - 1]
        else:
            return self._initial
        if n == 0:
            return w0
        cmd = self._cmd[n - 1]
        if self.lag_s <= 0.0:
            return cmd
        e = math.exp(-(t_s - t0) / self.lag_s)
        c0, c1, c2, c3 = cmd
        w00, w01, w02, w03 = w0
        return (c0 + (w00 - c0) * e, c1 + (w01 - c1) * e, c2 + (w02 - c2) * e,
                c3 + (w03 - c3) * e)  # fmt: skip

    def _propagate(self, t_s: float, before: int | None = None) -> np.ndarray:
        return np.array(self._propagate_tuple(t_s, before))

    def speed_tuple(self, t_s: float) -> tuple[float, ...]:
        """:meth:`speed` as a tuple of floats (cheaper when several are stacked)."""
        return self._propagate_tuple(t_s)

    def speed(self, t_s: float) -> np.ndarray:
        """Rotor speeds at ``t_s``, rad/s (a shared array: do not modify it)."""
        return self._propagate(t_s)
