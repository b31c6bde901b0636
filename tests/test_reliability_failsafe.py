"""Failsafes against real faults of the offboard companion: the link cut (fault proxy), the
companion killed with SIGKILL, the companion frozen with SIGSTOP.

The vehicle runs in this process (real time, 1 kHz physics) behind a UDP-in link; the
companion is a separate process streaming SET_ACTUATOR_CONTROL_TARGET at 250 Hz and asking
for OFFBOARD; between them sits :class:`quadpayload.bridge.tools.proxy.FaultProxy`. Delays are measured on the
vehicle's own clock: from the last motor command it accepted (``fc.last_valid_s``) to the
tick at which it left OFFBOARD (noted in its own loop), and on the wall clock from the fault
to the moment the test saw the mode change. The default run does one trial of each; benchmarks/
reliability.py runs 20 of each and prints the distributions.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from quadpayload.bridge.tools.proxy import FaultProxy, FaultSpec
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH
from quadpayload.sim.vehicle.flight_controller import Mode, Spawn
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from tests.bridge_harness import ROOT, free_udp_port

LOSS_T_S = 1.0  # COM_OF_LOSS_T of the shipped airframe
TOLERANCE_S = 0.050
HOVER_U = 0.7
#: Roll bias of the companion's commands (normalized): ~0.1 rad of tilt after 1.5 s open loop.
ROLL_BIAS = 0.0001

#: The companion: heartbeat, 250 Hz near-hover commands with a small roll bias (so the vehicle
#: is moving when the fault comes), OFFBOARD requested every 0.5 s after 1.3 s.
STREAMER = r"""
import os, sys, time
from quadpayload.sim.wire.dialect import register_with_mavutil
register_with_mavutil()
from pymavlink import mavutil
url, u, rate, bias = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
cmd = [u + bias, u - bias, u, u] + [0.0] * 4  # PX4 motors 1, 2 (right, left): a slow roll
conn = mavutil.mavlink_connection(url, source_system=255, source_component=191,
                                  dialect="quadpayload")
period, t0, k, next_mode = 1.0 / rate, time.monotonic(), 0, time.monotonic() + 1.3
print("streaming", flush=True)
while time.monotonic() - t0 < 120:
    k += 1
    now = time.monotonic()
    if k % 250 == 1:
        conn.mav.heartbeat_send(18, 8, 0, 0, 4)
    conn.mav.set_actuator_control_target_send(int(now * 1e6), 0, 1, 1, cmd)
    if now >= next_mode:
        conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        next_mode = now + 0.5
    while conn.recv_match(blocking=False) is not None:
        pass
    time.sleep(max(0.0, t0 + k * period - time.monotonic()))
"""


@dataclass(frozen=True)
class Trial:
    """One failsafe trial: delays (s) and what the vehicle did."""

    fault: str
    vehicle_delay_s: float
    """Vehicle time from the last accepted motor command to the action, minus COM_OF_LOSS_T."""
    wall_delay_s: float
    """Wall time from the fault to the action being seen by the test, minus COM_OF_LOSS_T
    (includes the time since the last command delivered, and the vehicle running late)."""
    mode_after: str
    hold_excursion_m: float | None


class Rig:
    """A vehicle thread, a fault proxy in front of it, and companions started on demand."""

    def __init__(self, params_path: Path | None = None) -> None:
        vport = free_udp_port()
        # --truth: the companion flies on PAYLOAD_STATE until its estimator lands.
        cfg = replace(VehicleConfig(spawn=Spawn(kind="hover"), truth=True), params_path=params_path,
                      links=(f"udpin:127.0.0.1:{vport}",))  # fmt: skip
        self.vehicle = VehicleRuntime(cfg)
        self.thread = threading.Thread(target=self.vehicle.run, name="vehicle", daemon=True)
        self.proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", vport), FaultSpec(),
                                duration_s=900)  # fmt: skip
        self.companion: subprocess.Popen | None = None
        self._companion_healthy = False
        self.switches: list[float] = []
        self._record_switches()

    def _record_switches(self) -> None:
        """Note the vehicle time of every change out of OFFBOARD, in the vehicle's own loop
        (``FlightController.update`` is called every physics tick with the vehicle time)."""
        fc = self.vehicle.fc
        update = fc.update

        def update_and_note(now_s: float, x: np.ndarray) -> None:
            was = fc.mode is Mode.OFFBOARD
            update(now_s, x)
            if was and fc.mode is not Mode.OFFBOARD:
                self.switches.append(now_s)

        fc.update = update_and_note

    def __enter__(self) -> Rig:
        # The poller below reads the vehicle clock; a short GIL switch interval keeps the
        # time between the vehicle's mode change and its observation to about 1 ms.
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(2e-4)
        self.thread.start()
        self.proxy.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_companion()
        self.proxy.stop()
        self.vehicle.stop()
        self.thread.join(5.0)
        sys.setswitchinterval(self._switch)

    def start_companion(self) -> None:
        self.stop_companion()
        port = self.proxy.listen_address[1]
        self.companion = subprocess.Popen(
            [sys.executable, "-c", STREAMER, f"udpout:127.0.0.1:{port}", str(HOVER_U), "250",
             str(ROLL_BIAS)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT,
        )  # fmt: skip

    def stop_companion(self) -> None:
        p = self.companion
        if p is None:
            return
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(signal.SIGCONT)
            p.kill()
        p.wait(timeout=10)
        if p.stdout:
            p.stdout.close()
        self.companion = None

    def wait_mode(self, want: bool, timeout_s: float) -> bool:
        """Wait until the vehicle is (``want``) or is not in OFFBOARD."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if (self.vehicle.fc.mode is Mode.OFFBOARD) == want:
                return True
            time.sleep(0.001)
        return False

    def describe(self) -> str:
        fc, x = self.vehicle.fc, self.vehicle.physics.x
        return (
            f"mode {fc.mode.name}, armed {fc.armed}, on ground {fc.on_ground}, terminated "
            f"{fc.terminated}, payload z {x[4]:.2f} m, tilt phi/theta {x[10]:.2f}/"
            f"{x[12]:.2f} rad, last command {self.vehicle.now_s - fc.last_valid_s:.2f} s ago, "
            f"companion exit {None if self.companion is None else self.companion.poll()}"
        )

    def payload_m(self) -> np.ndarray:
        return self.vehicle.physics.x[[0, 2, 4]].copy()

    def trial(self, fault: str, rng: np.random.Generator, hold_check_s: float = 0.0) -> Trial:
        """Engage OFFBOARD, inject ``fault`` after a random 0.2-0.8 s, measure."""
        # Only a companion whose link was cut may go on; a killed or frozen one is replaced.
        if fault != "cut" or self.companion is None or not self._companion_healthy:
            self.start_companion()
        self._companion_healthy = fault == "cut"
        self.proxy.restore()
        assert self.wait_mode(True, 20.0), f"the companion never got OFFBOARD: {self.describe()}"
        time.sleep(0.2 + 0.6 * rng.random())
        t_fault = time.monotonic()
        if fault == "cut":
            self.proxy.cut()
        elif fault == "kill":
            self.companion.send_signal(signal.SIGKILL)
        elif fault == "stop":
            self.companion.send_signal(signal.SIGSTOP)
        else:
            raise ValueError(fault)
        assert self.wait_mode(False, LOSS_T_S + 3.0), "still in OFFBOARD after the fault"
        t_seen = time.monotonic()
        fc = self.vehicle.fc
        now_s = self.switches[-1]
        trial_mode = fc.mode.name if fc.armed else "DISARMED"
        start = self.payload_m()
        excursion = None
        if hold_check_s > 0:
            end, excursion = time.monotonic() + hold_check_s, 0.0
            while time.monotonic() < end:
                excursion = max(excursion, float(np.linalg.norm(self.payload_m() - start)))
                time.sleep(0.005)
        if fault == "cut":
            # The same companion goes on (frozen ones are killed by the next start).
            self.proxy.restore()
        return Trial(fault, now_s - fc.last_valid_s - LOSS_T_S, t_seen - t_fault - LOSS_T_S,
                     trial_mode, excursion)  # fmt: skip


def run_trials(faults: tuple[str, ...], n: int, seed: int = 0, hold_check_s: float = 0.0,
               params_path: Path | None = None) -> list[Trial]:  # fmt: skip
    rng = np.random.default_rng(seed)
    out = []
    with Rig(params_path) as rig:
        for _ in range(n):
            for fault in faults:
                out.append(rig.trial(fault, rng, hold_check_s))
    return out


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


def _land_params(tmp_path: Path) -> Path:
    text = (
        Path(DEFAULT_PARAMS_PATH).read_text().replace("COM_OBL_RC_ACT\t5\t", "COM_OBL_RC_ACT\t4\t")
    )
    p = tmp_path / "land.params"
    p.write_text(text)
    return p


def test_with_com_obl_rc_act_land_a_killed_companion_sets_the_payload_down(tmp_path):
    with Rig(_land_params(tmp_path)) as rig:
        t = rig.trial("kill", np.random.default_rng(3))
        assert t.mode_after == "LAND" and t.vehicle_delay_s <= TOLERANCE_S
        end = time.monotonic() + 15.0
        while time.monotonic() < end and not rig.vehicle.fc.on_ground:
            time.sleep(0.05)
        fc = rig.vehicle.fc
        assert fc.on_ground, "not landed within 15 s"
        assert rig.payload_m()[2] <= 0.05
        assert fc.mode is Mode.LAND
