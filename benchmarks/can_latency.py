"""Latency and per-call cost of the DroneCAN motor path on python-can's virtual bus.

Prints, in microseconds:
- command latency, ``CanMotorOutput.send`` -> ``EscBus.poll`` returns it, same thread;
- the same with the two ends in two threads, the bridge at 250 Hz and the vehicle polling
  at 1 kHz and publishing esc.Status at 50 Hz (what the GIL and scheduling add);
- the cost of each call (median, p99, max), against the 1 ms per call limit;
- for comparison, dronecan's own encoder/decoder on the same messages.

Run: ``.venv/bin/python benchmarks/can_latency.py [--n 5000] [--interface qp_udp]``
(``qp_udp``: the loopback-UDP interface of :mod:`quadpayload.sim.wire.can_udp`, the one that crosses
processes; both ends still run in this process, each on its own port.)
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from quadpayload.bridge.flight.outputs_can import CanMotorOutput
from quadpayload.sim.vehicle.can_esc import EscBus


def stats_us(samples_s: list[float]) -> str:
    a = np.asarray(samples_s) * 1e6
    return (
        f"median {np.median(a):7.1f}  p99 {np.percentile(a, 99):7.1f}  max {a.max():7.1f}  "
        f"(n={a.size})"
    )


def timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


class CallCost:
    """Wall-clock and CPU (this thread) time of each call: CPU time excludes preemption."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def __call__(self, fn, *args):
        c0, t0 = time.thread_time(), time.perf_counter()
        result = fn(*args)
        self.wall.append(time.perf_counter() - t0)
        self.cpu.append(time.thread_time() - c0)
        return result

    def report(self, name: str) -> None:
        print(f"  {name:24s}wall {stats_us(self.wall)}")
        print(f"  {'':24s}cpu  {stats_us(self.cpu)}")


def channels(interface: str) -> tuple[str, str]:
    """Two channel names for the interface (qp_udp: two free two-port ranges)."""
    if interface != "qp_udp":
        return "bench-sync", "bench-thr"
    import socket

    out = []
    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a:
            a.bind(("127.0.0.1", 0))
            base = a.getsockname()[1]
            try:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
                    b.bind(("127.0.0.1", base + 1))
            except OSError:
                continue
        out.append(f"127.0.0.1:{base}-{base + 1}")
        if len(out) == 2:
            return out[0], out[1]
    raise RuntimeError("no free port pair")


def synchronous(n: int, interface: str, channel: str) -> None:
    rng = np.random.default_rng(0)
    with (
        EscBus(interface, channel, node_id=20) as esc,
        CanMotorOutput(interface, channel, node_id=1) as out,
    ):
        latency: list[float] = []
        send, poll_one, poll_empty, publish, status = (CallCost() for _ in range(5))
        for u in rng.uniform(0, 1, size=(n, 4)):
            t0 = time.perf_counter()
            send(out.send, u)
            got: list = []
            deadline = time.perf_counter() + 0.1
            while not got and time.perf_counter() < deadline:
                got = poll_one(esc.poll)
            latency.append(time.perf_counter() - t0)
            assert len(got) == 1 and np.max(np.abs(got[0] - u)) <= 0.5 / 8191 + 1e-12
            poll_empty(esc.poll)
            publish(esc.publish_status, u * 1000.0)
            status(out.status)
        print(f"same thread, {interface} bus, us:")
        print(f"  {'latency send -> poll':24s}wall {stats_us(latency)}")
        send.report("send()")
        poll_one.report("poll() until 1 command")
        poll_empty.report("poll() empty")
        publish.report("publish_status() 4 ESC")
        status.report("status() 12 frames in")
        tx_errors = esc.tx_errors + out.tx_errors
        print(f"  errors: esc {esc.errors}, out {out.errors}; tx errors {tx_errors}")


def threaded(duration_s: float, interface: str, channel: str) -> None:
    stop = threading.Event()
    sent: dict[int, float] = {}
    latency: list[float] = []
    poll_cost: list[float] = []
    send_cost: list[float] = []
    with (
        EscBus(interface, channel, node_id=20) as esc,
        CanMotorOutput(interface, channel, node_id=1) as out,
    ):

        def vehicle() -> None:
            next_t = time.perf_counter()
            k = 0
            while not stop.is_set():
                t0 = time.perf_counter()
                for u in esc.poll():
                    key = round(u[0] * 8191)
                    if key in sent:
                        latency.append(t0 - sent.pop(key))
                poll_cost.append(time.perf_counter() - t0)
                if k % 20 == 0:
                    esc.publish_status(np.full(4, 700.0))
                k += 1
                next_t += 1e-3
                time.sleep(max(0.0, next_t - time.perf_counter()))

        th = threading.Thread(target=vehicle, daemon=True)
        th.start()
        rng = np.random.default_rng(1)
        next_t = time.perf_counter()
        end = next_t + duration_s
        i = 0
        while next_t < end:
            u = rng.uniform(0, 1, 4)
            u[0] = (i % 8000 + 1) / 8191  # a tag to match the command on arrival
            t0 = time.perf_counter()
            sent[i % 8000 + 1] = t0
            out.send(u)
            send_cost.append(time.perf_counter() - t0)
            out.status()
            i += 1
            next_t += 4e-3
            time.sleep(max(0.0, next_t - time.perf_counter()))
        time.sleep(0.02)
        stop.set()
        th.join(timeout=1.0)
        print(f"two threads, 250 Hz commands, 1 kHz polls, {duration_s:.0f} s, us:")
        print(f"  latency send -> poll    {stats_us(latency)}  (bounded by the 1 ms poll period)")
        print(f"  send()                  {stats_us(send_cost)}")
        print(f"  poll()                  {stats_us(poll_cost)}")
        print(f"  commands sent {i}, received {esc.commands_received}, errors {esc.errors}")


def dronecan_reference(n: int) -> None:
    try:
        import dronecan
        from dronecan.transport import Frame, Transfer
    except ImportError:
        print("dronecan not installed: no reference figures")
        return
    from quadpayload.sim.wire.dronecan import (
        ESC_STATUS,
        RAW_COMMAND,
        EscStatus,
        decode_raw_command,
        encode_esc_status,
        encode_raw_command,
        transfer_frames,
    )

    esc_t = dronecan.uavcan.equipment.esc

    def theirs_raw() -> None:
        Transfer(source_node_id=1, payload=esc_t.RawCommand(cmd=[1, 2, 3, 4])).to_frames()

    enc_theirs = [timed(theirs_raw) for _ in range(n)]
    enc_ours = [
        timed(lambda: transfer_frames(encode_raw_command([1, 2, 3, 4]), RAW_COMMAND, 0))
        for _ in range(n)
    ]
    frame = Frame(0x504060A, transfer_frames(encode_raw_command([1, 2, 3, 4]), RAW_COMMAND, 0)[0])
    dec_theirs = [timed(lambda: Transfer().from_frames([frame])) for _ in range(n)]
    dec_ours = [timed(lambda: decode_raw_command(bytes(frame.bytes[:-1]))) for _ in range(n)]
    st = esc_t.Status(rpm=6685, esc_index=2, voltage=float("nan"))

    def theirs_status() -> None:
        Transfer(source_node_id=9, payload=st).to_frames()

    st_theirs = [timed(theirs_status) for _ in range(n)]
    st_ours = [
        timed(lambda: transfer_frames(encode_esc_status(EscStatus(2, 6685)), ESC_STATUS, 0))
        for _ in range(n)
    ]
    print("codec alone, us (ours vs dronecan 1.0.27):")
    print(f"  RawCommand encode  ours {stats_us(enc_ours)}")
    print(f"                     dronecan {stats_us(enc_theirs)}")
    print(f"  RawCommand decode  ours {stats_us(dec_ours)}")
    print(f"                     dronecan {stats_us(dec_theirs)}")
    print(f"  esc.Status encode  ours {stats_us(st_ours)}")
    print(f"                     dronecan {stats_us(st_theirs)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=5000, help="commands in the synchronous run")
    parser.add_argument("--seconds", type=float, default=5.0, help="length of the threaded run")
    parser.add_argument("--interface", default="virtual", choices=("virtual", "qp_udp"),
                        help="python-can interface (default virtual)")  # fmt: skip
    args = parser.parse_args()
    sync_channel, thr_channel = channels(args.interface)
    synchronous(args.n, args.interface, sync_channel)
    threaded(args.seconds, args.interface, thr_channel)
    dronecan_reference(min(args.n, 2000))


if __name__ == "__main__":
    main()
