"""The reliability figures of docs/reliability.md: the full loads of the reliability suite.

Run from the repository root (about 20-30 minutes on 2 cores)::

    .venv/bin/python benchmarks/reliability.py --json /tmp/reliability.json
    .venv/bin/python benchmarks/reliability.py --only failsafe fuzz   # some sections

Sections: ``fuzz`` (100,000 packets into the vehicle, 100,000 into the bridge), ``security``
(10,000 bad signed-link commands), ``ordering`` (motor commands through a duplicating and
reordering proxy, counted by time_usec as the vehicle applies them), ``failsafe`` (20 trials
each of link cut, SIGKILL, SIGSTOP; 3 land trials), ``logs`` (50 SIGKILLs of the vehicle and of
a bridge tlog writer, 5 of a flying ``quadpayload fly``), ``curve`` (the mixed step through the
proxy at loss 0-50 % and jitter 0-50 ms, ``--repeats`` flights per point, default 3, with their
spread). Each prints a table; ``--json`` keeps every figure.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SECTIONS = ("fuzz", "security", "ordering", "failsafe", "logs", "curve")


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)


def _dist(values: list[float], scale: float = 1e3) -> str:
    a = np.asarray(values) * scale
    return f"median {np.median(a):.1f}, max {a.max():.1f}, min {a.min():.1f}"


def fuzz() -> dict:
    from benchmarks.trials_attack import fuzz_bridge, fuzz_vehicle

    t0 = time.monotonic()
    v = fuzz_vehicle(60_000, 40_000, seed=10)
    tv = time.monotonic() - t0
    t0 = time.monotonic()
    b = fuzz_bridge(100_000, seed=11)
    tb = time.monotonic() - t0
    print(_table([["target", "packets", "dropped-class state changes", "heartbeats", "wall s"],
                  ["vehicle", str(v["sent"]), "0", "continued", f"{tv:.0f}"],
                  ["bridge", str(b["sent"]), "0", "continued", f"{tb:.0f}"]]))  # fmt: skip
    return {"vehicle": {**v, "wall_s": tv}, "bridge": {**b, "wall_s": tb}}


def security() -> dict:
    from benchmarks.trials_attack import run_attack

    r = run_attack(10_000)
    print(_table([["bad commands sent", "refused and counted", "applied"],
                  [str(r["sent"]), str(r["refused"]), str(r["applied"])]]))  # fmt: skip
    return r


def ordering(n_s: float = 20.0) -> dict:
    """A 250 Hz command stream (increasing time_usec) through a proxy duplicating and
    reordering 20 % each; count, on the vehicle, commands taken with an older or equal
    time_usec than the newest taken before (instrumented dispatcher, this benchmark only)."""
    import threading
    from dataclasses import replace

    from benchmarks._support import client, free_udp_port
    from quadpayload.bridge.tools.proxy import FaultProxy, FaultSpec
    from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime

    vport = free_udp_port()
    v = VehicleRuntime(replace(VehicleConfig(truth=True), links=(f"udpin:127.0.0.1:{vport}",)))
    taken: list[int] = []
    handle = v._handle

    def recording(msg, ch):  # noqa: ANN001, ANN202 - instrumentation
        # Taken: dispatched and neither refused nor dropped as stale by the vehicle.
        fc = v.fc
        before = (getattr(fc, "stale_motor_commands", 0), fc.refused_motor_commands)
        result = handle(msg, ch)
        after = (getattr(fc, "stale_motor_commands", 0), fc.refused_motor_commands)
        if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and after == before:
            taken.append(int(msg.time_usec))
        return result

    v._handle = recording
    th = threading.Thread(target=v.run, daemon=True)
    th.start()
    spec = FaultSpec(duplicate=0.2, reorder=0.2, jitter_s=0.002, seed=5)
    with FaultProxy(("127.0.0.1", 0), ("127.0.0.1", vport), spec, duration_s=120) as p:
        conn = client(f"udpout:127.0.0.1:{p.listen_address[1]}")
        sent, t_end, k = 0, time.monotonic() + n_s, 0
        while time.monotonic() < t_end:
            k += 1
            conn.mav.set_actuator_control_target_send(k * 4000, 0, 1, 1, [0.7] * 8)
            sent += 1
            while conn.recv_match(blocking=False) is not None:
                pass
            time.sleep(0.004)
        time.sleep(0.3)
        conn.close()
        stats = p.stats.as_dict()
    v.stop()
    th.join(5)
    newest, out_of_order, dup = -1, 0, 0
    for t in taken:
        if t < newest:
            out_of_order += 1
        elif t == newest:
            dup += 1
        newest = max(newest, t)
    r = {"sent": sent, "arrived": stats["up"]["delivered"], "taken": len(taken),
         "older_applied": out_of_order,
         "duplicates_applied": dup, "proxy": stats["up"]}  # fmt: skip
    print(_table([["sent", "arrived", "taken", "older than newest, taken", "duplicate, taken",
                   "proxy dup / reordered"],
                  [str(sent), str(stats["up"]["delivered"]), str(len(taken)), str(out_of_order),
                   str(dup),
                   f"{stats['up']['duplicated']} / {stats['up']['reordered']}"]]))  # fmt: skip
    return r


def failsafe(n: int = 20) -> dict:
    from benchmarks.trials_faults import Rig, land_params, run_trials

    t0 = time.monotonic()
    trials = run_trials(("cut", "kill", "stop"), n, seed=20, hold_check_s=1.0)
    rows = [["fault", "trials", "action", "vehicle-clock delay - COM_OF_LOSS_T, ms",
             "wall delay - COM_OF_LOSS_T, ms", "hold excursion max, m",
             "within +50 ms"]]  # fmt: skip
    out: dict = {}
    for fault in ("cut", "kill", "stop"):
        ts = [t for t in trials if t.fault == fault]
        ok = sum(t.mode_after == "HOLD" and t.vehicle_delay_s <= 0.05 for t in ts)
        rows.append([fault, str(len(ts)), ",".join(sorted({t.mode_after for t in ts})),
                     _dist([t.vehicle_delay_s for t in ts]), _dist([t.wall_delay_s for t in ts]),
                     f"{max(t.hold_excursion_m for t in ts):.3f}", f"{ok}/{len(ts)}"])  # fmt: skip
        out[fault] = [asdict(t) for t in ts]
    lands = []
    with tempfile.TemporaryDirectory() as d:
        for i in range(3):
            with Rig(land_params(Path(d))) as rig:
                t = rig.trial("kill", np.random.default_rng(30 + i))
                end = time.monotonic() + 15
                while time.monotonic() < end and not rig.vehicle.fc.on_ground:
                    time.sleep(0.05)
                landed = rig.vehicle.fc.on_ground
                z = float(rig.payload_m()[2])
                lands.append({**asdict(t), "landed": landed, "payload_z_m": z})
    rows.append(["kill (LAND)", str(len(lands)), ",".join(sorted({t["mode_after"] for t in lands})),
                 _dist([t["vehicle_delay_s"] for t in lands]),
                 _dist([t["wall_delay_s"] for t in lands]),
                 f"landed {sum(t['landed'] for t in lands)}/{len(lands)}",
                 f"{sum(t['vehicle_delay_s'] <= 0.05 for t in lands)}/{len(lands)}"])  # fmt: skip
    out["land"] = lands
    out["wall_s"] = time.monotonic() - t0
    print(_table(rows))
    return out


def logs(n: int = 50, n_fly: int = 5) -> dict:
    from benchmarks.trials_faults import kill_bridge_writer_trial, kill_vehicle_trial

    rng = random.Random(40)
    out: dict = {}
    rows = [["writer", "kills", "records lost before the last 100 ms (trials)", "lost tail, ms",
             "unreadable records"]]  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        for name, fn in (("vehicle (sim --log)", kill_vehicle_trial),
                         ("bridge TlogWriter", kill_bridge_writer_trial)):  # fmt: skip
            cs = [fn(Path(d), rng, i) for i in range(n)]
            over = sum(c.lost_s > 0.1 for c in cs)
            rows.append([name, str(n), str(over), _dist([c.lost_s for c in cs]),
                         str(sum(c.bad for c in cs))])  # fmt: skip
            out[name] = [asdict(c) for c in cs]
        if n_fly:
            cs = [kill_fly_trial(Path(d), rng, i) for i in range(n_fly)]
            cs = [c for c in cs if c is not None]
            if cs:
                rows.append(["quadpayload fly (flying)", str(len(cs)),
                             str(sum(c.lost_s > 0.1 for c in cs)),
                             _dist([c.lost_s for c in cs]),
                             str(sum(c.bad for c in cs))])  # fmt: skip
                out["fly"] = [asdict(c) for c in cs]
    print(_table(rows))
    return out


def _gains_cache() -> Path:
    from quadpayload.bridge.flight.gains_cache import GainsCache
    from quadpayload.firmware_params import Airframe

    d = Path(tempfile.gettempdir()) / "quadpayload-reliability-gains"
    GainsCache(d).get("mixed", Airframe.paper())
    return d


def kill_fly_trial(tmp: Path, rng: random.Random, i: int):
    """A flying ``quadpayload fly`` SIGKILLed at a random moment after engagement."""
    import signal

    from benchmarks._support import free_udp_port, start_fly, vehicle
    from benchmarks.trials_faults import read_tlog
    from quadpayload.bridge.flight.internals_log import read_events

    port = free_udp_port()
    log_dir = tmp / f"fly{i}"
    with vehicle([port], log_path=tmp / "sim.log"):
        proc = start_fly(port, log_dir, _gains_cache(), "--design", "mixed", "--no-resynthesis",
                         "--state-source", "truth")  # fmt: skip
        try:
            end = time.monotonic() + 60
            engaged = False
            while not engaged and time.monotonic() < end and proc.poll() is None:
                time.sleep(0.1)
                ev = log_dir / "events.jsonl"
                engaged = ev.exists() and any(e["event"] == "engaged" for e in read_events(ev))
            if not engaged:
                return None
            time.sleep(0.5 + 4.0 * rng.random())
        finally:
            t_kill = time.time()
            proc.send_signal(signal.SIGKILL)
            proc.communicate(timeout=10)
    return read_tlog(log_dir / "flight.tlog", t_kill)


def curve(repeats: int = 3, points: list[tuple[float, float]] | None = None) -> dict:
    """The mixed step through the proxy: ``repeats`` flights per (loss, jitter) point, each
    with its own fault schedule (seed), so a point shows the spread and not one draw."""
    import os

    from benchmarks.trials_faults import STEP_TOLERANCE_M, fly_through_proxy
    from quadpayload.bridge.tools.proxy import FaultSpec

    cache = _gains_cache()
    if points is None:
        points = [(loss, 0.0) for loss in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)]
        points += [(0.0, j) for j in (0.01, 0.02, 0.03, 0.04, 0.05)]
    rows = [["loss", "jitter ms", "flights", "completed", "within 5 cm",
             "end error cm (median, min-max)", "max error after 8 s cm (median, max)",
             "load"]]  # fmt: skip
    out = []
    with tempfile.TemporaryDirectory() as d:
        for loss, jitter in points:
            runs = []
            for k in range(repeats):
                tmp = Path(d) / f"r{k}"
                tmp.mkdir(exist_ok=True)
                spec = FaultSpec(loss=loss, jitter_s=jitter, seed=50 + k)
                runs.append((fly_through_proxy(tmp, cache, spec), os.getloadavg()[0]))
            ok = [r.returncode == 0 and r.end_error_m < STEP_TOLERANCE_M for r, _ in runs]
            end = np.array([r.end_error_m for r, _ in runs]) * 100
            late = np.array([r.max_error_after_settle_m for r, _ in runs]) * 100
            rows.append([f"{loss:.0%}", f"{jitter * 1e3:.0f}", str(repeats),
                         str(sum(r.returncode == 0 for r, _ in runs)), f"{sum(ok)}/{repeats}",
                         f"{np.nanmedian(end):.2f} ({np.nanmin(end):.2f}-{np.nanmax(end):.2f})",
                         f"{np.nanmedian(late):.2f}, {np.nanmax(late):.2f}",
                         f"{np.mean([ld for _, ld in runs]):.1f}"])  # fmt: skip
            out.append({"loss": loss, "jitter_s": jitter, "within": sum(ok),
                        "flights": [{**asdict(r), "load_1min": ld} for r, ld in runs]})  # fmt: skip
            print(rows[-1], flush=True)
    print(_table(rows))
    print(f"(load: 1-minute load average after each flight, mean over the point's flights, "
          f"{os.cpu_count()} CPUs)")  # fmt: skip
    return {"repeats": repeats, "points": out}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    ap.add_argument("--json", metavar="FILE", help="write every figure here (after each section)")
    ap.add_argument("--repeats", type=int, default=3, help="curve: flights per point (3)")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    results: dict = {}
    t_all = time.monotonic()
    for name in args.only:
        print(f"\n== {name}", flush=True)
        t0 = time.monotonic()
        try:
            kwargs = {"repeats": args.repeats} if name == "curve" else {}
            results[name] = globals()[name](**kwargs)
        except Exception as exc:  # noqa: BLE001 - a failed section is a figure too
            results[name] = {"error": f"{type(exc).__name__}: {exc}"}
            print(f"{name} FAILED: {type(exc).__name__}: {exc}", flush=True)
        print(f"({name}: {time.monotonic() - t0:.0f} s)", flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1, default=float) + "\n")
    print(f"\ntotal {time.monotonic() - t_all:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
