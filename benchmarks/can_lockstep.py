"""Wall time per lockstep step when each step's motor command comes over CAN.

A lockstep ``quadpayload sim --can-interface qp_udp`` in its own process; this process
answers each PAYLOAD_STATE with one esc.RawCommand (the probe in benchmarks/can_probe.py;
tests/test_bridge_can_flight.py checks with it only that each command advances the vehicle by
one period). Goal: at most 40 ms a step on a loaded 2-core machine (a lockstep flight of the
step mission then takes under 2 minutes); waiting on MAVLink alone took 50-80 ms.

Run: ``.venv/bin/python benchmarks/can_lockstep.py [STEPS]`` (default 200).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.can_probe import free_port_range, lockstep_steps_on_can_commands  # noqa: E402

GOAL_S = 0.040


def main() -> int:
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    base = free_port_range(2)
    with tempfile.TemporaryDirectory() as d:
        advances, wall = lockstep_steps_on_can_commands(
            f"127.0.0.1:{base}-{base + 1}", Path(d), steps
        )
    per_step = wall / len(advances)
    print(f"{len(advances)} lockstep steps on CAN commands in {wall:.2f} s of wall time: "
          f"{per_step * 1e3:.1f} ms a step (goal {GOAL_S * 1e3:.0f} ms): "
          f"{'met' if per_step <= GOAL_S else 'NOT met'}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
