"""What the benchmarks report about the machine they ran on (it is shared and virtual).

Also runnable: ``python benchmarks/machine.py probe SECONDS CPU OUT.json`` runs
:func:`tick_probe` pinned to CPU and writes its late ticks, so a benchmark can ask, for
each late tick of its own, whether the machine held up an idle loop at the same moment.
"""

from __future__ import annotations

import bisect
import json
import os
import sys
from collections.abc import Sequence


def cpu_steal_jiffies(cpu: int | None = None) -> tuple[int, int]:
    """(steal, total) jiffies from /proc/stat: time the hypervisor gave our vCPUs to others.

    ``cpu=None`` sums all vCPUs (an idle one dilutes the figure); ``cpu=N`` reads vCPU N.
    """
    tag = "cpu" if cpu is None else f"cpu{cpu}"
    try:
        with open("/proc/stat") as fh:
            for line in fh:
                name, *values = line.split()
                if name == tag:
                    fields = [int(v) for v in values]
                    return (fields[7] if len(fields) > 7 else 0), sum(fields)
    except (OSError, ValueError):
        pass
    return 0, 0


def steal_fraction(before: tuple[int, int], after: tuple[int, int]) -> float | None:
    """Stolen share of the time between two :func:`cpu_steal_jiffies` readings."""
    if after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


def tick_probe(seconds: float, period_s: float = 1e-3) -> tuple[int, list[tuple[float, float]]]:
    """A loop that only sleeps to each tick: (ticks, [(due monotonic s, lateness s)] of the
    ticks more than 1 ms late).

    The floor any real-time loop on this machine starts from: what the OS and the hypervisor
    add, with no work in the loop. It waits in select(), as the vehicle does.
    """
    import select
    import socket
    import time

    late: list[tuple[float, float]] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        n = max(1, int(seconds / period_s))
        t0 = time.monotonic()
        for k in range(1, n + 1):
            due = t0 + k * period_s
            while (remaining := due - time.monotonic()) > 0:
                select.select([sock], [], [], remaining)
            lateness = time.monotonic() - due
            if lateness > 1e-3:
                late.append((due, lateness))
    return n, late


def shared_late_ticks(
    late: Sequence[Sequence[float]], probe_late: Sequence[Sequence[float]], window_s: float = 1e-3
) -> int:
    """How many of ``late`` (due, lateness) were due within ``window_s`` of a probe tick that
    was late too: moments when the whole machine, not the loop's own work, held it up.

    A tick late only because the loop was still catching up after such a moment is not
    counted: the count is the part the loop could not have avoided, no more.
    """
    dues = sorted(d for d, _ in probe_late)
    shared = 0
    for due, _ in late:
        i = bisect.bisect_left(dues, due - window_s)
        if i < len(dues) and dues[i] <= due + window_s:
            shared += 1
    return shared


def _probe_cli(argv: list[str]) -> int:
    seconds, cpu, out = float(argv[0]), int(argv[1]), argv[2]
    os.sched_setaffinity(0, {cpu})
    n, late = tick_probe(seconds)
    with open(out, "w") as fh:
        json.dump({"ticks": n, "late": late}, fh)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "probe":
        raise SystemExit(_probe_cli(sys.argv[2:]))
    print(__doc__, file=sys.stderr)
    raise SystemExit(2)
