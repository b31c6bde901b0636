"""Lockstep speed of the PX4 SITL backend, flown by the PX4-side peer over TCP.

Both ends run in this process's two threads (the backend in one, the peer in the main
thread), as PX4 SITL and the simulator would on one machine. Prints the vehicle seconds per
wall second (the real-time factor) and the wall time per step, next to the machine's load;
compare with ``benchmarks/vehicle_lockstep.py`` (the vehicle's own lockstep over MAVLink/UDP).

Run: ``.venv/bin/python benchmarks/px4_backend.py [SECONDS]``
"""

from __future__ import annotations

import os
import sys
import threading
import time

from quadpayload.sim.vehicle.px4_backend import Px4Backend, Px4BackendConfig
from quadpayload.sim.vehicle.px4_peer import Px4Peer


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    backend = Px4Backend(Px4BackendConfig(port=0, duration_s=seconds + 1.0))
    thread = threading.Thread(target=backend.run, daemon=True)
    thread.start()
    peer = Px4Peer(backend.address, backend.airframe)
    peer.fly(0.5)  # connection set up, kernels loaded
    peer.setpoint.armed, peer.setpoint.altitude_m = True, 2.5
    load0 = os.getloadavg()[0]
    cpu0, wall0, t0 = time.process_time(), time.perf_counter(), peer.time_usec
    peer.fly(seconds)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    vehicle_s = (peer.time_usec - t0) * 1e-6
    steps = vehicle_s / backend.config.step_s
    peer.close()
    thread.join(timeout=10)
    print(f"PX4 backend lockstep (step {backend.config.step_s * 1e3:g} ms, physics "
          f"{1 / backend.config.physics_dt_s:g} Hz, climb to 2.5 m and hover)")  # fmt: skip
    print(
        f"  vehicle time {vehicle_s:.1f} s in {wall:.2f} s wall: {vehicle_s / wall:.2f}x real time"
    )
    print(
        f"  wall per step {wall / steps * 1e6:.0f} us; CPU (both ends) {cpu / steps * 1e6:.0f} us"
    )
    print(f"  load average at start {load0:.2f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
