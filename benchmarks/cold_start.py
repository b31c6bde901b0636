"""Cold start: when ``quadpayload sim`` on an empty numba cache sends its first HEARTBEAT.

Starts the vehicle with a fresh, empty ``NUMBA_CACHE_DIR`` (what a first run after
``pip install`` meets), listens on its link and prints, in seconds from the launch: the first
HEARTBEAT and its system_status (MAV_STATE_BOOT while the physics compiles), the answer to an
arming request sent then (refused, with the STATUSTEXT), and the first HEARTBEAT that is not
BOOT (the physics ready). Goal (issue 20): first HEARTBEAT <= 2 s; MAVSDK gives up after 10 s
and MAVSDK's heartbeat timeout is 3 s, so the largest gap between heartbeats is printed too.
The machine's load average is printed beside the figures: on a loaded 2-core box every
figure stretches with it.

Run: ``.venv/bin/python benchmarks/cold_start.py [--warm] [--runs N]``
(``--warm``: the project's own cache instead, to compare).
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time

from pymavlink.dialects.v20 import common as mav

GOAL_FIRST_HEARTBEAT_S = 2.0


def one_run(warm: bool) -> dict[str, float | str]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    env = dict(os.environ)
    cache = tempfile.TemporaryDirectory()
    if not warm:
        env["NUMBA_CACHE_DIR"] = cache.name
    parser = mav.MAVLink(None, 255, 190)
    parser.robust_parsing = True
    out: dict[str, float | str] = {"load_1min": os.getloadavg()[0]}
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadpayload.bridge.cli", "sim", "--link",
         f"udpout:127.0.0.1:{port}"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    sock.settimeout(600.0)
    last_hb, max_gap = None, 0.0
    try:
        while "ready_s" not in out:
            data, addr = sock.recvfrom(65536)
            for msg in parser.parse_buffer(data) or []:
                t = time.monotonic() - t0
                kind = msg.get_type()
                if kind == "HEARTBEAT":
                    if last_hb is not None:
                        max_gap = max(max_gap, t - last_hb)
                    last_hb = t
                    if "first_heartbeat_s" not in out:
                        out["first_heartbeat_s"] = t
                        out["first_status"] = mav.enums["MAV_STATE"][msg.system_status].name
                        if msg.system_status == mav.MAV_STATE_BOOT:
                            arm = parser.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                            sock.sendto(arm.pack(parser), addr)
                    if msg.system_status != mav.MAV_STATE_BOOT:
                        out["ready_s"] = t
                elif kind == "COMMAND_ACK" and msg.command == 400 and "arm_result" not in out:
                    out["arm_result"] = mav.enums["MAV_RESULT"][msg.result].name
                elif kind == "STATUSTEXT" and "statustext" not in out:
                    out["statustext"] = msg.text
    finally:
        proc.kill()
        proc.wait()
        sock.close()
        cache.cleanup()
    out["max_heartbeat_gap_s"] = max_gap
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warm", action="store_true", help="use the project's numba cache")
    ap.add_argument("--runs", type=int, default=1)
    args = ap.parse_args()
    for i in range(args.runs):
        r = one_run(args.warm)
        first = float(r["first_heartbeat_s"])
        verdict = "met" if first <= GOAL_FIRST_HEARTBEAT_S else "NOT met"
        print(f"run {i + 1} ({'warm' if args.warm else 'empty'} cache, load {r['load_1min']:.1f}):"
              f" first HEARTBEAT {first:.2f} s ({r['first_status']}; goal "
              f"{GOAL_FIRST_HEARTBEAT_S:g} s: {verdict})"
              f", arm then: {r.get('arm_result', '-')} '{r.get('statustext', '')}', ready "
              f"{float(r['ready_s']):.1f} s, largest heartbeat gap "
              f"{float(r['max_heartbeat_gap_s']):.2f} s", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
