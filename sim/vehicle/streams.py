"""Which telemetry streams are due when: PX4's default rates per link mode and the schedule.

The builders live in :mod:`quadpayload.sim.vehicle.telemetry` (``BUILDERS``); a
:class:`StreamSchedule` per link says which of them are due at a vehicle time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from quadpayload.sim.vehicle.telemetry import BUILDERS

#: PX4's onboard-mode default rates, Hz (the companion link).
ONBOARD_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "SYSTEM_TIME": 1.0,
    "HOME_POSITION": 0.5,
    "HIGHRES_IMU": 50.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "ACTUATOR_OUTPUT_STATUS": 10.0,
    "ESC_STATUS": 10.0,
    "PAYLOAD_STATE": 50.0,
}

#: PX4's normal-mode (ground station) default rates, Hz; 0 = not streamed.
NORMAL_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "SYSTEM_TIME": 1.0,
    "HOME_POSITION": 0.5,
    "HIGHRES_IMU": 0.0,
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 0.0,
    "LOCAL_POSITION_NED": 1.0,
    "ODOMETRY": 0.0,
    "GLOBAL_POSITION_INT": 5.0,
    "ACTUATOR_OUTPUT_STATUS": 1.0,
    "ESC_STATUS": 1.0,
    "PAYLOAD_STATE": 5.0,
}

RATE_TABLES: dict[str, Mapping[str, float]] = {
    "onboard": ONBOARD_RATES_HZ,
    "normal": NORMAL_RATES_HZ,
}


class StreamSchedule:
    """Which streams are due at a vehicle time, per link (PX4 keeps rates per link).

    Intervals are in seconds of vehicle time; an interval of 0 means "every tick"; ``None``
    means off. Due times advance by whole intervals, so the long-run rate is exact even when
    the tick period does not divide the interval.

    Parameters
    ----------
    defaults_hz
        Default rate of each stream, Hz (0 = off).
    every_tick
        Streams sent at every tick by default (lockstep's per-step state).
    disabled
        Streams that are off and stay off (:meth:`enabled` is False; the exact state
        without ``--truth``).
    """

    def __init__(
        self,
        defaults_hz: Mapping[str, float],
        every_tick: Iterable[str] = (),
        disabled: Iterable[str] = (),
    ) -> None:
        self._defaults: dict[str, float | None] = {}
        for name in BUILDERS:
            hz = defaults_hz.get(name, 0.0)
            self._defaults[name] = (1.0 / hz) if hz > 0 else None
        for name in every_tick:
            self._defaults[name] = 0.0
        self.disabled = frozenset(disabled)
        for name in self.disabled:
            self._defaults[name] = None
        self.interval_s: dict[str, float | None] = dict(self._defaults)
        self._next_s: dict[str, float] = {name: 0.0 for name in BUILDERS}
        self._earliest_s = 0.0

    def set_interval(self, name: str, interval_s: float | None, now_s: float) -> None:
        """Set a stream's interval (None = off); the next sample goes out at once."""
        self.interval_s[name] = interval_s
        self._next_s[name] = now_s
        self._earliest_s = min(self._earliest_s, now_s)

    def enabled(self, name: str) -> bool:
        """Whether the stream may be turned on (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE)."""
        return name not in self.disabled

    def reset(self, name: str, now_s: float) -> None:
        """Back to the default interval."""
        self.set_interval(name, self._defaults[name], now_s)

    def interval_us(self, name: str) -> int:
        """MESSAGE_INTERVAL's encoding: -1 off, else microseconds."""
        iv = self.interval_s[name]
        return -1 if iv is None else int(round(iv * 1e6))

    def due(self, now_s: float, eps_s: float = 1e-9) -> list[str]:
        """Streams due at ``now_s`` (in batch order); advances their next due time."""
        if now_s + eps_s < self._earliest_s:
            return []  # the common case at 1 kHz: nothing due this tick
        out = []
        earliest = math.inf
        next_s = self._next_s
        soon = now_s + eps_s
        for name, iv in self.interval_s.items():
            if iv is None:
                continue
            nxt = next_s[name]
            if soon >= nxt:
                out.append(name)
                nxt += iv
                # After a pause (or an interval change) do not send a burst to catch up.
                if not nxt > soon - iv:
                    nxt = now_s + iv
                next_s[name] = nxt
            if nxt < earliest:
                earliest = nxt
        self._earliest_s = earliest
        return out
