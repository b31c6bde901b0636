"""How late the fault proxy releases delayed datagrams, against its seeded schedule.

Each datagram goes client -> proxy -> server on loopback, one at a time; its one-way time
minus the delay the schedule gave it is the proxy's lateness (scheduling, the GIL, the
machine's load). Goal: at most 30 ms on a loaded 2-core machine (tests/test_proxy.py checks
only that no datagram leaves before its time).

Run: ``.venv/bin/python benchmarks/proxy_delay.py [N]`` (default 300).
"""

from __future__ import annotations

import socket
import sys
import time

import numpy as np

from quadpayload.bridge.tools.proxy import FaultProxy, FaultSpec, fault_schedule

GOAL_S = 0.030


def main() -> int:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    spec = FaultSpec(delay_s=0.03, jitter_s=0.02, seed=5)
    scheduled = np.array([f.delays_s[0] for f in fault_schedule(spec, "up", n)])
    client, server = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    client.bind(("127.0.0.1", 0))
    server.bind(("127.0.0.1", 0))
    server.settimeout(5.0)
    lat = np.empty(n)
    with FaultProxy(("127.0.0.1", 0), server.getsockname(), spec, duration_s=600) as p:
        for i in range(n):
            t0 = time.monotonic()
            client.sendto(b"%d" % i, p.listen_address)
            server.recv(100)
            lat[i] = time.monotonic() - t0
    client.close()
    server.close()
    late_ms = (lat - scheduled) * 1e3
    print(f"{n} datagrams, delay 30 ms + U(0, 20 ms): released late by median "
          f"{np.median(late_ms):.2f} ms, p99 {np.percentile(late_ms, 99):.2f} ms, max "
          f"{late_ms.max():.2f} ms (goal {GOAL_S * 1e3:.0f} ms: "
          f"{'met' if late_ms.max() <= GOAL_S * 1e3 else 'NOT met'}); early: "
          f"{int((late_ms < 0).sum())}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
