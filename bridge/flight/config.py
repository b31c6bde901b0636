"""What a flight is asked to do: :class:`FlightConfig` (rates, limits, end action) and the
file names of a flight's log directory."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.firmware_params.validate import check_positive

log = logging.getLogger(__name__)

TLOG_FILE = "flight.tlog"
#: Onboard streams the bridge turns off on its own link (SET_MESSAGE_INTERVAL -1).
UNUSED_STREAMS: tuple[str, ...] = (
    "HIGHRES_IMU", "ATTITUDE_QUATERNION", "ODOMETRY", "GLOBAL_POSITION_INT",
)  # fmt: skip
GAINS_FILE = "gains.json"
END_ACTIONS = ("hold", "land")
#: What the law flies on (``fly --state-source``), the default first: the bridge's estimate,
#: or the vehicle's exact state (PAYLOAD_STATE, sent with ``sim --truth``) for comparison.
STATE_SOURCES = ("estimate", "truth")
_MAV_MODE_FLAG_SAFETY_ARMED = 128


class FlightError(QuadPayloadError, RuntimeError):
    """The flight could not start or had to stop (says why and what to check)."""


@dataclass(frozen=True)
class FlightConfig:
    """How the bridge flies.

    Attributes
    ----------
    design
        Flight design (:data:`quadpayload.bridge.control.flight_designs.FLIGHT_DESIGNS`):
        ``robust-mixed`` (default), ``mixed``, ``hinf``, ``h2`` or ``lqr``.
    prefilter
        Pass the mission's reference through the set-point prefilter
        (:mod:`quadpayload.bridge.control.prefilter`): a set-point jump becomes a move
        without overshoot; smooth references pass unchanged.
    rate_hz
        Control rate, Hz; the vehicle is asked to stream ATTITUDE and PAYLOAD_STATE at it.
    max_age_s
        An input older than this (wall clock) ends the flight: hand-back to Hold.
    end_action
        ``hold`` or ``land``: the mode the vehicle is switched to at the end.
    pre_stream_s
        Vehicle time of hover commands before OFFBOARD is requested, s (PX4: >= 1 s).
    start_timeout_s
        Wall-clock limit for telemetry to arrive and for the pre-stream to complete, s.
    mode_timeout_s
        Wall-clock limit for the hand-back mode change to be acknowledged, s.
    max_tilt_rad
        Safety envelope: a quad tilt (angle of body z from vertical) beyond this ends the
        flight with a hand-back, rad. The linear design is only valid near hover.
    max_error_m
        Safety envelope: a payload farther than this from the reference ends the flight, m.
    arrival_tolerance_m
        At the mission's end the payload must be within this of the reference, or the flight
        ends "off target" (hand-back, exit 1) instead of "mission complete", m. A flight that
        stayed inside the envelope can still have failed to track.
    """

    design: str = "robust-mixed"
    rate_hz: float = 250.0
    max_age_s: float = 0.25
    end_action: str = "hold"
    pre_stream_s: float = 1.2
    start_timeout_s: float = 20.0
    mode_timeout_s: float = 1.0
    max_tilt_rad: float = 0.8
    max_error_m: float = 3.0
    arrival_tolerance_m: float = 0.25
    prefilter: bool = True

    def __post_init__(self) -> None:
        check_positive("--arrival-tolerance", self.arrival_tolerance_m, FlightError)
        if not (math.isfinite(self.max_tilt_rad) and 0 < self.max_tilt_rad < math.pi / 2):
            raise FlightError(f"--max-tilt must be within 0 .. 90 deg, got {self.max_tilt_rad}")
        check_positive("--max-error", self.max_error_m, FlightError)
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 2000.0):
            raise FlightError(f"--rate must be within 1 .. 2000 Hz, got {self.rate_hz:g}")
        check_positive("--max-age", self.max_age_s, FlightError)
        if self.end_action not in END_ACTIONS:
            raise FlightError(f"end action must be one of {', '.join(END_ACTIONS)}")
        if self.pre_stream_s < 1.0:
            raise FlightError("pre_stream_s must be >= 1 s: PX4 refuses OFFBOARD before that")
