"""A motor command refused mid-flight (``MotorCommandError``): the flight ends with an error
and hands the vehicle back to Hold, never flies on or crashes.

The bridge's own law cannot produce such a command (its speeds are clipped to [0, 1] and
refused when non-finite before they reach the output), so the fault is injected at the one
place it can come from: the output is the real ``MavlinkMotorOutput``, handed a NaN vector
(as a broken mixer would hand it) from the 150th mission step on; its own check refuses it.
The flight runs in this process (``Flight``) against ``quadpayload sim`` in lockstep.
"""

from __future__ import annotations

import math

import pytest

from quadpayload.bridge.flight.config import FlightConfig
from quadpayload.bridge.flight.flight import Flight
from quadpayload.bridge.flight.gains_cache import GainsCache
from quadpayload.bridge.flight.internals_log import read_events, read_internals
from quadpayload.bridge.flight.mission import MissionSpec
from quadpayload.bridge.flight.outputs import MavlinkMotorOutput
from quadpayload.bridge.flight.session import connect
from tests.bridge_harness import free_udp_port, vehicle

FAULT_AFTER_STEPS = 150


class NanAfterEngagement(MavlinkMotorOutput):
    """The real output; from the given mission step on it is handed NaN instead."""

    def __init__(self, *args, flight_steps, **kwargs):
        super().__init__(*args, **kwargs)
        self._flight_steps = flight_steps
        self.refused = 0

    def send(self, u_px4):
        if self._flight_steps() >= FAULT_AFTER_STEPS:
            self.refused += 1
            u_px4 = [math.nan] * 4
        super().send(u_px4)


@pytest.mark.slow  # ~10 s: a lockstep vehicle, the default design made once
def test_a_refused_motor_command_mid_flight_ends_it_with_a_hand_back(tmp_path):
    port = free_udp_port()
    log_dir = tmp_path / "log"
    said = []
    with vehicle([port], "--realism", "ideal", "--lockstep", log_path=tmp_path / "sim.log"):
        config = FlightConfig()
        session = connect(f"udpin:127.0.0.1:{port}", config.rate_hz, 60.0, log_dir,
                          say=said.append)  # fmt: skip
        try:
            gains, _ = GainsCache(tmp_path / "cache").get(config.design, session.airframe)
            flight = None
            output = NanAfterEngagement(session.conn, session.conn.target_system,
                                        session.conn.target_component,
                                        flight_steps=lambda: flight.steps)  # fmt: skip
            flight = Flight(session.conn, session.params, gains, MissionSpec(kind="step"), output,
                            config, log_dir, say=said.append, resynthesize=False)  # fmt: skip
            outcome = flight.run()
        finally:
            session.tlog.close()
            session.conn.close()
    assert outcome.reason == "error" and not outcome.ok
    assert "non-finite value; refused" in outcome.message
    # handed back: the vehicle confirmed Hold (set_mode waits for its heartbeat saying so)
    assert outcome.handed_back and "vehicle switched to HOLD" in outcome.message
    # it stopped at the first refused command: no step after it, exactly one refusal
    assert output.refused == 1 and outcome.steps == FAULT_AFTER_STEPS
    assert len(read_internals(log_dir / "internals.csv")["t_s"]) == FAULT_AFTER_STEPS
    (end,) = [e for e in read_events(log_dir / "events.jsonl") if e["event"] == "end"]
    assert end["reason"] == "error" and end["handed_back"]
