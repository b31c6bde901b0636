"""What the benchmarks report about the machine they ran on (it is shared and virtual)."""

from __future__ import annotations


def cpu_steal_jiffies() -> tuple[int, int]:
    """(steal, total) jiffies from /proc/stat: time the hypervisor gave our vCPUs to others."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields)


def bare_tick_lateness(seconds: float = 3.0, period_s: float = 1e-3) -> float:
    """Share of ticks more than 1 ms late for a loop that only sleeps to each tick.

    The floor any real-time loop on this machine starts from: what the OS and the hypervisor
    add, with no work in the loop.
    """
    import select
    import socket
    import time

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:  # select() as the vehicle
        sock.bind(("127.0.0.1", 0))
        n = max(1, int(seconds / period_s))
        late = 0
        t0 = time.monotonic()
        for k in range(1, n + 1):
            due = t0 + k * period_s
            while (remaining := due - time.monotonic()) > 0:
                select.select([sock], [], [], remaining)
            if time.monotonic() - due > 1e-3:
                late += 1
    return late / n
