"""Failsafes against real faults of the offboard companion: the link cut (fault proxy), the
companion killed with SIGKILL, the companion frozen with SIGSTOP.

The vehicle runs in this process (real time, 1 kHz physics) behind a UDP-in link; the
companion is a separate process streaming SET_ACTUATOR_CONTROL_TARGET at 250 Hz and asking
for OFFBOARD; between them sits :class:`quadpayload.bridge.tools.proxy.FaultProxy`. Delays are
measured on the vehicle's own clock: from the last motor command it accepted (``fc.last_valid_s``)
to the tick at which it left OFFBOARD (noted in its own loop), and on the wall clock from the fault
to the moment the test saw the mode change. The default run does one trial of each; benchmarks/
reliability.py runs 20 of each and prints the distributions.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from benchmarks.trials_faults import (
    Rig,
    Trial,
    land_params,
    run_trials,
)
from quadpayload.sim.vehicle.flight_controller import Mode

TOLERANCE_S = 0.050


def _check(trials: list[Trial]) -> None:
    for t in trials:
        assert t.mode_after == "HOLD", t
        assert -0.005 <= t.vehicle_delay_s <= TOLERANCE_S, t
        # The wall delay depends on the machine's load (the real-time loop may run late): it
        # is reported by benchmarks/reliability.py, not asserted here.
        if t.hold_excursion_m is not None:
            assert t.hold_excursion_m < 0.5, t


def test_link_cut_companion_killed_and_frozen_each_end_in_hold_in_time():
    trials = run_trials(("cut", "kill", "stop"), 1, seed=1, hold_check_s=1.0)
    _check(trials)


@pytest.mark.slow
def test_twenty_trials_of_each_fault():
    _check(run_trials(("cut", "kill", "stop"), 20, seed=2, hold_check_s=1.0))


def test_with_com_obl_rc_act_land_a_killed_companion_sets_the_payload_down(tmp_path):
    with Rig(land_params(tmp_path)) as rig:
        t = rig.trial("kill", np.random.default_rng(3))
        assert t.mode_after == "LAND" and t.vehicle_delay_s <= TOLERANCE_S
        end = time.monotonic() + 15.0
        while time.monotonic() < end and not rig.vehicle.fc.on_ground:
            time.sleep(0.05)
        fc = rig.vehicle.fc
        assert fc.on_ground, "not landed within 15 s"
        assert rig.payload_m()[2] <= 0.05
        assert fc.mode is Mode.LAND
