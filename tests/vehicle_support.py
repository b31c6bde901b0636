"""Test support for the simulated vehicle (a vehicle in a thread, a pymavlink client): its home
is benchmarks/_support.py, which the benchmarks share."""

from __future__ import annotations

from benchmarks._support import (  # noqa: F401 - re-exported for the tests
    CLIENT_COMPID,
    CLIENT_SYSID,
    HOVER,
    client,
    command,
    drain,
    free_tcp_port,
    free_udp_port,
    qp,
    recv,
    running_vehicle,
    send_motor,
    set_mode,
    stream_for_vehicle_time,
    stream_motors,
)
