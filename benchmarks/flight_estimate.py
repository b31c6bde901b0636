"""The step and the star flown in two processes (lockstep) on the estimate and on the truth.

Prints, per case, the tracking figures against the truth (the vehicle's own ``.tlog``, scored
by ``quadpayload log summary --truth``) and the estimator's figures, with the load average.
The goals (issues 15 and 19, the vehicle at ``nominal`` realism):

- motors, mixed design: step final error <= 3 cm, settling within 20 % of the same flight on
  the truth; star RMS <= 3 cm;
- rates (``--output rates``, on the estimate): step within 3 cm, settling within 30 % of the
  motor-level mixed design's; star within 3 cm RMS; 2 cm at ``--realism ideal``.

Usage::

    python benchmarks/flight_estimate.py [CASE ...]

CASE is ``OUTPUT:MISSION:REALISM:SOURCE[:DESIGN]`` (e.g. ``motors:step:nominal:estimate``,
``rates:star:ideal:estimate``, ``motors:step:nominal:truth:robust-mixed``; the design defaults
to mixed); without one, every case of the goals above.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._support import cli, fly, free_udp_port, vehicle  # noqa: E402

DEFAULT_CASES = (
    "motors:step:nominal:truth", "motors:step:nominal:estimate", "motors:star:nominal:estimate",
    "rates:step:nominal:estimate", "rates:star:nominal:estimate",
    "rates:step:ideal:estimate", "rates:star:ideal:estimate",
)  # fmt: skip


def fly_case(case: str, tmp: Path, cache: Path) -> dict:
    """Fly one case; its summary (``log summary --truth --json``) plus the wall time."""
    output, mission, realism, source, *design = case.split(":")
    port = free_udp_port()
    out = tmp / case.replace(":", "-")
    truth = out / "vehicle.tlog"
    out.mkdir(parents=True)
    sim = ["--lockstep", "--realism", realism, "--log", str(truth)]
    if source == "truth":
        sim.append("--truth")
    extra = ["--design", design[0] if design else "mixed", "--no-resynthesis",
             "--max-age", "2", "--mission", mission, "--state-source", source]  # fmt: skip
    if output == "rates":
        extra += ["--output", "rates"]
    elif source == "estimate":
        extra += ["--motor-lag", "0.03" if realism == "nominal" else "0"]
    t0 = time.monotonic()
    with vehicle([port], *sim, log_path=out / "sim.log"):
        res = fly(port, out / "log", cache, *extra, timeout_s=900)
    wall = time.monotonic() - t0
    if res.returncode != 0:
        return {"case": case, "error": res.stderr.strip().splitlines()[-1], "wall_s": wall}
    s = subprocess.run(cli("log", "summary", str(out / "log"), "--truth", str(truth), "--json"),
                       capture_output=True, text=True, timeout=300, check=True)  # fmt: skip
    summary = json.loads(s.stdout)
    summary.update(case=case, wall_s=wall)
    return summary


def main(argv: list[str]) -> int:
    cases = argv or list(DEFAULT_CASES)
    with tempfile.TemporaryDirectory(prefix="qp-flight-estimate-") as d:
        tmp = Path(d)
        cache = tmp / "gains"
        for case in cases:
            load = os.getloadavg()[0]
            s = fly_case(case, tmp, cache)
            if "error" in s:
                print(f"{case:32s} FAILED: {s['error']} (load {load:.1f})", flush=True)
                continue
            est = s.get("estimation", {})
            track = (f"final {100 * s['final_error_m']:.2f} cm, settling "
                     f"{s.get('settling_time_s', float('nan')):.2f} s"
                     if s["mission"] == "step"
                     else f"RMS {100 * s['rms_error_m']:.2f} cm, peak "
                     f"{100 * s['peak_error_m']:.2f} cm")  # fmt: skip
            estim = (f"; estimate: payload RMS {1e3 * est['payload_position_rms_m']:.1f} mm, "
                     f"NEES in band {100 * est['nees_in_band_fraction']:.1f} %, outliers "
                     f"{est['outliers_dropped']}" if est else "")  # fmt: skip
            print(f"{case:32s} {track}{estim} (true; {s['wall_s']:.0f} s wall, load "
                  f"{load:.1f} -> {os.getloadavg()[0]:.1f})", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
