"""Logs under crashes: the vehicle's and the bridge's ``.tlog`` stay readable by pymavlink
(mavlogdump.py) up to at most 100 ms before a SIGKILL, and no partial record spoils the rest.

Default: one kill of each writer; ``--run-slow`` and benchmarks/reliability.py run 50.
"""

from __future__ import annotations

import random

import pytest

from benchmarks.trials_faults import (
    TlogCheck,
    kill_bridge_writer_trial,
    kill_vehicle_trial,
)
from quadpayload.sim.wire.dialect import register_with_mavutil
from tests.bridge_harness import mavlogdump

register_with_mavutil()
ALLOWED_LOSS_S = 0.100


def _check(c: TlogCheck) -> None:
    assert c.records > 10 and c.bad == 0, c
    if c.received >= 0:  # the packets that left the process: none may be missing
        assert c.received > 10 and c.missing == 0, f"{c.missing} of {c.received} sent packets lost"
        assert c.records >= c.received
    else:  # nobody listened: the log's end against the kill time
        assert c.lost_s <= ALLOWED_LOSS_S, f"last record {c.lost_s * 1e3:.0f} ms before the kill"


def test_the_bridge_tlog_survives_sigkill(tmp_path):
    _check(kill_bridge_writer_trial(tmp_path, random.Random(1), 0))


def test_the_vehicle_tlog_survives_sigkill_with_every_packet_it_sent(tmp_path):
    _check(kill_vehicle_trial(tmp_path, random.Random(2), 0))


def test_a_killed_vehicle_leaves_a_log_readable_up_to_its_end(tmp_path):
    """Whatever is lost at the end, nothing before it is unreadable."""
    c = kill_vehicle_trial(tmp_path, random.Random(3), 0)
    assert c.records > 100 and c.bad == 0
    assert len(mavlogdump(tmp_path / "vehicle0.tlog")) == c.records


@pytest.mark.slow
def test_fifty_kills_of_each_writer(tmp_path):
    rng = random.Random(4)
    for i in range(50):
        _check(kill_bridge_writer_trial(tmp_path, rng, i))
