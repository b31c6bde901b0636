"""The bridge's two-process test helpers (a vehicle process, the bridge CLI): their home is
benchmarks/_support.py, which the benchmarks share."""

from __future__ import annotations

from benchmarks._support import (  # noqa: F401 - re-exported for the tests
    MAVLOGDUMP,
    ROOT,
    VehicleProcess,
    cli,
    fly,
    free_udp_port,
    mavlogdump,
    start_fly,
    stop_process,
    vehicle,
)
