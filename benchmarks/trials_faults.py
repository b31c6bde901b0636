"""Fault trials behind the failsafe, log and link tests and benchmarks/reliability.py.

Link cuts, killed and frozen companions against an in-process vehicle; SIGKILLed log writers;
the mixed step flown through a lossy, jittery proxy. Every trial returns a record that the
tests assert on and the benchmark prints.
"""

from __future__ import annotations

import contextlib
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from benchmarks._support import ROOT, cli, fly, free_udp_port, vehicle
from quadpayload.bridge.tools.proxy import FaultProxy, FaultSpec
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH
from quadpayload.sim.plant.state import PAYLOAD_POSITION, PHI, THETA, ZP
from quadpayload.sim.vehicle.flight_controller import Mode, Spawn
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime

# -------------------- failsafe (tests/test_reliability_failsafe.py)
LOSS_T_S = 1.0  # COM_OF_LOSS_T of the shipped airframe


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
            f"{fc.terminated}, payload z {x[ZP]:.2f} m, tilt phi/theta {x[PHI]:.2f}/"
            f"{x[THETA]:.2f} rad, last command {self.vehicle.now_s - fc.last_valid_s:.2f} s ago, "
            f"companion exit {None if self.companion is None else self.companion.poll()}"
        )

    def payload_m(self) -> np.ndarray:
        return self.vehicle.physics.x[PAYLOAD_POSITION].copy()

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


def land_params(tmp_path: Path) -> Path:
    text = (
        Path(DEFAULT_PARAMS_PATH).read_text().replace("COM_OBL_RC_ACT\t5\t", "COM_OBL_RC_ACT\t4\t")
    )
    p = tmp_path / "land.params"
    p.write_text(text)
    return p


# -------------------- logs (tests/test_reliability_logs.py)
@dataclass(frozen=True)
class TlogCheck:
    records: int
    bad: int
    last_s: float
    lost_s: float
    """Kill time minus the last record's time, s."""
    received: int = -1
    """Packets a listener got from the killed process (-1: nobody listened)."""
    missing: int = 0
    """Of those, packets the log does not hold (in order, byte for byte): lost records."""


def read_tlog(path: Path, t_kill: float, received: bytes | None = None) -> TlogCheck:
    """Read every record with pymavlink; count the unreadable ones. With ``received`` (the
    datagrams a listener got from the writer, concatenated), count the packets it got that the
    log lacks: the log must hold every one of them, in the order they were sent (other records
    may come between them)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="quadpayload", robust_parsing=True)
    n, bad, last = 0, 0, 0.0
    logged = bytearray()
    try:
        for _ in range(10_000_000):
            m = log.recv_msg()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                bad += 1
                continue
            n += 1
            last = m._timestamp
            logged += m.get_msgbuf()
    finally:
        log.close()
    if received is None:
        return TlogCheck(n, bad, last, t_kill - last)
    got = _packets(received)
    held = _packets(bytes(logged))
    # The vehicle's log also holds records it never sends (its truth, PAYLOAD_STATE without
    # --truth): every packet received must be in the log, in order, among those.
    kept, j = 0, 0
    for packet in got:
        while j < len(held) and held[j] != packet:
            j += 1
        if j == len(held):
            break
        kept += 1
        j += 1
    return TlogCheck(n, bad, last, t_kill - last, received=len(got), missing=len(got) - kept)


def _packets(stream: bytes) -> list[bytes]:
    """Split concatenated MAVLink 2 packets (as the vehicle sends them) at their lengths."""
    out, i = [], 0
    while i + 3 <= len(stream):
        assert stream[i] == 0xFD, f"not a MAVLink 2 packet at byte {i}"
        size = 12 + stream[i + 1] + (13 if stream[i + 2] & 1 else 0)
        out.append(stream[i : i + size])
        i += size
    return out


def kill_vehicle_trial(tmp_path: Path, rng: random.Random, i: int, mode: str = "onboard"
                       ) -> TlogCheck:  # fmt: skip
    """``quadpayload sim --log`` streaming to a UDP listener (PX4's ``mode`` stream rates);
    SIGKILL after a random number of its packets (once its telemetry runs). Everything the
    listener got, also what was still in its socket buffer at the kill, must be in the log."""
    tlog = tmp_path / f"vehicle{i}.tlog"
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    listener.bind(("127.0.0.1", 0))
    link = f"udpout:127.0.0.1:{listener.getsockname()[1]}?mode={mode}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    received = bytearray()
    proc = subprocess.Popen(cli("sim", "--link", link, "--log", str(tlog)), cwd=ROOT, **quiet)
    try:
        listener.settimeout(30.0)  # a cold start compiles first
        # 300-900 packets: 1-3 s of the onboard streams
        kill_after = 300 + rng.randrange(600)
        while len(_packets(bytes(received))) < kill_after:
            received += listener.recv(65536)
    finally:
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        listener.settimeout(0.2)
        try:
            while True:  # sent before the kill, still queued here
                received += listener.recv(65536)
        except TimeoutError:
            pass
        listener.close()
    return read_tlog(tlog, t_kill, bytes(received))


#: A bridge-side writer: quadpayload.sim.wire.tlog.TlogWriter logging a 500 Hz packet stream.
BRIDGE_WRITER = r"""
import sys, time
from quadpayload.sim.wire.dialect import mavlink as qp
from quadpayload.sim.wire.tlog import TlogWriter
enc = qp.MAVLink(None, 255, 191)
w = TlogWriter(sys.argv[1])
print("writing", flush=True)
k = 0
while True:
    k += 1
    w.write_packet(qp.MAVLink_set_actuator_control_target_message(
        k, 0, 1, 1, [0.7] * 8).pack(enc))
    if k % 5 == 0:
        cls = qp.MAVLink_payload_state_message
        w.write_packet(cls(k, *([0] * (len(cls.fieldnames) - 1))).pack(enc))
    time.sleep(0.002)
"""


def kill_bridge_writer_trial(tmp_path: Path, rng: random.Random, i: int) -> TlogCheck:
    tlog = tmp_path / f"bridge{i}.tlog"
    proc = subprocess.Popen([sys.executable, "-c", BRIDGE_WRITER, str(tlog)],
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)  # fmt: skip
    try:
        assert proc.stdout.readline().strip() == "writing"
        time.sleep(0.2 + 0.8 * rng.random())
    finally:
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
    return read_tlog(tlog, t_kill)


# -------------------- link (tests/test_reliability_link.py)
STEP = np.array([-1.0, 1.0, 1.0])


STEP_TOLERANCE_M = 0.05


@dataclass(frozen=True)
class FlightResult:
    loss: float
    jitter_s: float
    returncode: int
    end_error_m: float
    max_error_after_settle_m: float
    reason: str
    stderr_tail: str


def fly_through_proxy(tmp_path: Path, cache: Path, spec: FaultSpec) -> FlightResult:
    """The mixed design's step (real time, 250 Hz) with the proxy between vehicle and bridge."""
    import json

    from quadpayload.bridge.flight.internals_log import read_internals

    bridge_port = free_udp_port()
    log_dir = tmp_path / f"loss{spec.loss:g}_jitter{spec.jitter_s * 1e3:g}"
    with FaultProxy(("127.0.0.1", 0), ("127.0.0.1", bridge_port), spec, duration_s=300) as p:
        # the paper's mixed gain: no margin for the nominal preset's 30 ms rotor lag
        with vehicle([p.listen_address[1]], "--realism", "ideal", log_path=tmp_path / "sim.log"):
            res = fly(bridge_port, log_dir, cache, "--design", "mixed", "--no-resynthesis",
                      "--state-source", "truth", timeout_s=240)  # fmt: skip
    end_err, settle_err, reason = float("nan"), float("nan"), "no log"
    try:
        d = read_internals(log_dir / "internals.csv")
        pos = d["x"][:, [0, 2, 4]]
        target = pos[0] + STEP
        err = np.linalg.norm(pos - target, axis=1)
        end_err = float(err[-1])
        late = d["t_s"] >= d["t_s"][0] + 8.0  # the paper's step settles within ~5 s
        settle_err = float(err[late].max()) if late.any() else float("nan")
        reason = json.loads((log_dir / "outcome.json").read_text())["reason"]
    except Exception as exc:  # noqa: BLE001 - reported in the table, not raised
        reason = f"{reason}: {exc}"
    return FlightResult(spec.loss, spec.jitter_s, res.returncode, end_err, settle_err, reason,
                        res.stderr[-300:])  # fmt: skip
