"""The building blocks of every sensor model: noise streams, sample rate and latency, all on
the vehicle's clock. (White noise and random-walk biases are drawn inside each model, in
Python floats, from one draw per sample: :class:`NoiseRows`.)

Each model draws from its own generator (:func:`generators`), so a model's noise depends only
on the seed and on when it samples, never on what the other models do.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Generic, TypeVar

import numpy as np

from quadpayload.firmware_params.validate import check_positive

T = TypeVar("T")

#: Models that draw noise, each with its own stream of the seed (order fixed: append only).
STREAMS: tuple[str, ...] = ("estimate", "imu", "cable", "esc", "wind")


def generators(seed: int) -> dict[str, np.random.Generator]:
    """One independent generator per model in :data:`STREAMS`, from ``seed``."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(c) for name, c in zip(STREAMS, children, strict=True)}


class NoiseRows:
    """Rows of ``width`` standard normals, drawn ``block`` rows at a time.

    The generator fills a block element by element, so row k equals the k-th call of
    ``rng.standard_normal(width)``: the same stream, for a seed, as one draw per sample
    (a model rebuilt on the same generator, after a ``SIM_*`` change, starts at the next
    block: still deterministic for a seed). Plain lists: the models use the values one by
    one in Python floats, where indexing a numpy array costs more than the arithmetic.
    """

    def __init__(self, rng: np.random.Generator, width: int, block: int = 256) -> None:
        self._rng, self.width, self._block = rng, width, block
        self._rows: list[list[float]] = []
        self._next = 0

    def next(self) -> list[float]:
        if self._next == len(self._rows):
            self._rows = self._rng.standard_normal((self._block, self.width)).tolist()
            self._next = 0
        row = self._rows[self._next]
        self._next += 1
        return row


class RateSampler:
    """Says when a model takes its next sample: every ``1 / rate_hz`` s of vehicle time.

    Due times advance by whole periods, so the long-run rate is exact when the vehicle's tick
    does not divide the period; a sample is taken at the first tick at or after its due time.
    A rate of 0 means every time the sampler is asked.
    """

    def __init__(self, rate_hz: float) -> None:
        check_positive("sample rate (Hz)", rate_hz, ValueError, allow_zero=True)
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self._next_s = -math.inf

    def due(self, now_s: float, eps_s: float = 1e-9) -> bool:
        if now_s + eps_s < self._next_s:
            return False
        if self._next_s == -math.inf or now_s - self._next_s >= self.period_s:
            self._next_s = now_s + self.period_s  # first sample, or after a pause: no burst
        else:
            self._next_s += self.period_s
        return True


class DelayLine(Generic[T]):
    """Samples stamped with their sample time, visible ``latency_s`` later.

    :meth:`visible` gives the newest sample whose sample time is at least ``latency_s``
    before now, or None before the first one is due.
    """

    def __init__(self, latency_s: float) -> None:
        check_positive("latency (s)", latency_s, ValueError, allow_zero=True)
        self.latency_s = float(latency_s)
        self._queue: deque[tuple[float, T]] = deque()
        self._current: tuple[float, T] | None = None

    def push(self, time_s: float, sample: T) -> None:
        self._queue.append((time_s, sample))

    def ready(self, now_s: float, eps_s: float = 1e-9) -> list[T]:
        """Every sample that became visible since the last call, oldest first (a reading
        that is sent once, such as the encoder's)."""
        q, limit, out = self._queue, now_s - self.latency_s + eps_s, []
        while q and q[0][0] <= limit:
            self._current = q.popleft()
            out.append(self._current[1])
        return out

    def visible(self, now_s: float, eps_s: float = 1e-9) -> T | None:
        q, limit = self._queue, now_s - self.latency_s + eps_s
        while q and q[0][0] <= limit:
            self._current = q.popleft()
        return None if self._current is None else self._current[1]
