"""The CAN lockstep probe shared by tests/test_bridge_can_flight.py and
benchmarks/can_lockstep.py: a lockstep vehicle in its own process answering each CAN motor
command with one step, and a run of free UDP ports for the qp_udp CAN channel."""

from __future__ import annotations

import random
import socket
import time

from benchmarks._support import client, free_udp_port, recv, vehicle
from quadpayload.bridge.flight.outputs_can import CanMotorOutput

PROBE_STEPS = 200
#: Longest wait for the vehicle's answer to one command (an event, not a speed goal: the
#: figure in ms per step is benchmarks/can_lockstep.py's).
REPLY_TIMEOUT_S = 10.0


def free_port_range(n: int, host: str = "127.0.0.1") -> int:
    """First port of n consecutive UDP ports free on ``host`` right now."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000 - n)
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(family, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((host, p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port range")


def lockstep_steps_on_can_commands(can_channel: str, tmp_path, steps: int = PROBE_STEPS
                                   ) -> tuple[list[float], float]:  # fmt: skip
    """Answer each PAYLOAD_STATE of a lockstep vehicle with one hover command on CAN; return
    the vehicle time (s) each answer advanced its clock by, and the wall time it all took."""
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    advances: list[float] = []
    try:
        with (
            CanMotorOutput("qp_udp", can_channel, node_id=1) as out,
            vehicle(
                [port],
                "--lockstep",
                "--truth",  # the probe paces itself on PAYLOAD_STATE
                "--can-interface",
                "qp_udp",
                "--can-channel",
                can_channel,
                log_path=tmp_path / "probe-sim.log",
            ),  # fmt: skip
        ):
            last = conn.recv_match(type="PAYLOAD_STATE", blocking=True, timeout=30.0)
            assert last is not None, "no telemetry from the lockstep vehicle"
            t0 = time.monotonic()
            for _ in range(steps):
                out.send([0.7] * 4)
                m = recv(conn, "PAYLOAD_STATE", REPLY_TIMEOUT_S,
                         lambda m, t=last.time_usec: m.time_usec > t)  # fmt: skip
                assert m is not None, f"no step after command {len(advances) + 1} on CAN"
                advances.append((m.time_usec - last.time_usec) * 1e-6)
                last = m
            wall = time.monotonic() - t0
    finally:
        conn.close()
    return advances, wall
