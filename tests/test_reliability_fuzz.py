"""Fuzzing: random and mutated MAVLink packets into the vehicle and into the bridge.

Packets are built with pymavlink (the project dialect) from random field values, then
mutated: wrong CRC, truncated, oversized, wrong target ids, unknown message ids, random bytes.
Those a vehicle must drop change nothing; the rest (valid framing, random fields) may do what
they say but never stop the loop, the heartbeats or make the state non-finite.

The default run sends a few thousand packets; ``--run-slow`` and benchmarks/reliability.py
send 100,000.
"""

from __future__ import annotations

import random

import pytest

from benchmarks.trials_attack import (
    BRIDGE_MESSAGES,
    VEHICLE_MESSAGES,
    fuzz_bridge,
    fuzz_vehicle,
    random_message,
)


def test_the_vehicle_drops_bad_packets_without_effect_and_survives_random_fields():
    counts = fuzz_vehicle(2800, 1000, seed=1)
    # The dropped class (2400 damaged packets and 400 wrongly addressed ones, which parse) was
    # counted as errors (at least once per damaged datagram).
    assert counts["errors"] >= 2400


@pytest.mark.slow
def test_one_hundred_thousand_packets_into_the_vehicle():
    fuzz_vehicle(60_000, 40_000, seed=2)


def test_every_handled_message_id_is_in_the_fuzz_set():
    handled = {"COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SET_MODE", "TIMESYNC",
               "SET_ACTUATOR_CONTROL_TARGET", "HIL_ACTUATOR_CONTROLS",
               "FILE_TRANSFER_PROTOCOL"}  # fmt: skip
    assert handled <= set(VEHICLE_MESSAGES)
    rng = random.Random(0)
    for name in VEHICLE_MESSAGES + BRIDGE_MESSAGES:
        assert random_message(rng, name).get_type() == name


def test_the_bridge_connection_and_telemetry_survive_fuzzed_input():
    counts = fuzz_bridge(3000, seed=3)
    assert counts["rejected"] > 0  # NaN/inf fields were seen and refused


@pytest.mark.slow
def test_one_hundred_thousand_packets_into_the_bridge():
    fuzz_bridge(100_000, seed=4)
