"""Wall time of the LMI designs: median per design, cvxpy canonicalization and solver apart.

Levers measured (each row changes one thing against "default"):

- ``default``: scaled, only the needed LMI blocks, the decoupled blocks of the plant
  (``decouple=True``), cached DPP problem re-solved (the flight case: gains re-made for new
  parameter values on the companion).
- ``full``: as default, but one 19-state problem (``decouple=False``).
- ``split``: as default, plus the even/odd split of the 180-degree symmetry
  (``structure=True``; more conservative with the default step, see docs/synthesis.md).
- ``cold``: same formulation, but the problem is built and canonicalized afresh each time.
- ``unscaled``: cached, but in raw units (rad/s beside rad).
- ``naive``: a straightforward formulation (the paper's blocks as printed: a full Z block
  for H2, the symmetric bounded-real LMI with its w block, a separate X > 0), built fresh.
- ``scs``: the default path with SCS instead of Clarabel (its result is certified or refused).
- ``qdldl``: the default path with Clarabel's own defaults (qdldl LDL, all threads) instead of
  the settings in ``quadpayload.bridge.control.lmi_problem.CLARABEL_OPTS`` (faer LDL, one
  thread, no iterative refinement).
- ``refine``: the default path with Clarabel's iterative refinement switched back on.

Each row gives the median wall time and the median CPU time of this process
(``time.process_time``, all its threads): on a shared machine the wall time includes waiting
for a CPU, so the CPU time is the fairer figure.

``--behaviour`` prints instead the Section 4 table of docs/synthesis.md (bounds, achieved
norms, sigma_max(T_zinf w) at 0.01 rad/s, step metrics on the linear and the nonlinear loop),
with the step and metrics of tests/test_synthesis_paper.py.

``--vertices 1,2,4,8`` times the robust synthesis of ``designs/robust.toml`` (issue 16) over
boxes with that many vertices (nominal; rotor lag; + payload mass; + cable length), margin
certificates included; ``--robust-table`` prints the table nominal vs robust of
docs/synthesis.md (margins on a 30 ms / 4 ms airframe, the nonlinear step with and without
the prefilter, norms).

Run: ``.venv/bin/python benchmarks/synthesis.py [--behaviour] [--repeat N] [--designs h2,hinf,mixed]
[--levers default,full,split,cold,unscaled,naive,scs,qdldl,refine]``. The machine's load is
printed first: on a shared machine the figures scale with it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from quadpayload.bridge.control import lmi_problem
from quadpayload.bridge.control.design import DesignConfig
from quadpayload.bridge.control.lmi_problem import scaled
from quadpayload.bridge.control.synthesis import SynthesisError, synthesize
from quadpayload.bridge.control.tracking import extended_model
from quadpayload.firmware_params import Airframe


def naive_solve(design: str, model, cfg: DesignConfig, gamma: float) -> tuple[float, float, str]:
    """Straightforward cvxpy formulation (no scaling, no structure, no parameters)."""
    import cvxpy as cp

    s = scaled(model, cfg, scale=False)
    n, m = 19, 4
    from quadpayload.bridge.control.tracking import weighted_output

    z2, zi = weighted_output(cfg.h2), weighted_output(cfg.hinf)
    A, B1, B2 = s.A, s.B1, s.B2
    X = cp.Variable((n, n), symmetric=True)
    R = cp.Variable((m, n))
    AXR = A @ X + X @ A.T + B2 @ R + R.T @ B2.T
    cons = [X >> 1e-7 * np.eye(n)]
    obj = cp.Minimize(0)
    if design in ("h2", "mixed"):
        Z = cp.Variable((z2.C.shape[0], z2.C.shape[0]), symmetric=True)
        CXR = z2.C @ X + z2.D @ R
        cons += [AXR + B1 @ B1.T << -1e-7 * np.eye(n), cp.bmat([[Z, CXR], [CXR.T, X]]) >> 0]
        obj = cp.Minimize(cp.trace(Z))
    if design in ("hinf", "mixed"):
        g = cp.Variable() if design == "hinf" else gamma
        nz = zi.C.shape[0]
        CXR = zi.C @ X + zi.D @ R
        M = cp.bmat(
            [
                [AXR, CXR.T, B1],
                [CXR, -g * np.eye(nz), np.zeros((nz, m))],
                [B1.T, np.zeros((m, nz)), -g * np.eye(m)],
            ]
        )
        cons.append(M << -1e-7 * np.eye(n + nz + m))
        if design == "hinf":
            obj = cp.Minimize(g)
        U = cp.Variable((m, m), symmetric=True)
        c = cfg.constraints
        cons += [cp.bmat([[U, R], [R.T, X]]) >> 0, cp.diag(U) <= c.input_max_rad_s**2 / c.alpha]
        e0 = np.array(c.initial_error).reshape(-1, 1)
        cons.append(cp.bmat([[np.array([[c.alpha]]), e0.T], [e0, X]]) >> 0)
    prob = cp.Problem(obj, cons)
    t0 = time.perf_counter()
    prob.solve(solver="CLARABEL")
    wall = time.perf_counter() - t0
    solve = float(prob.solver_stats.solve_time)
    return wall - solve, solve, str(prob.status)


def behaviour_table() -> None:
    """Print the Section 4 table (Markdown) for the default configuration."""
    import importlib.util
    from pathlib import Path

    from quadpayload.bridge.control import certificates as cert
    from quadpayload.bridge.control.tracking import weighted_output
    from quadpayload.sim.plant.model import Plant

    path = Path(__file__).resolve().parents[1] / "tests" / "test_synthesis_paper.py"
    spec = importlib.util.spec_from_file_location("synthesis_paper", path)
    paper = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(paper)
    af = Airframe.paper()
    plant = Plant.from_airframe(af)
    model = extended_model(af)
    zi = weighted_output(DesignConfig().hinf)
    print(
        "| design | bound H2 | achieved H2 | bound Hinf | achieved Hinf | sigma(0.01) "
        "| slowest pole | rise (lin/NL) s | settle 5% (lin/NL) s "
        "| RMS att. rate (lin/NL) rad/s | max swing (lin/NL) rad | final err NL m "
        "| omega range NL rad/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for d in ("h2", "hinf", "mixed", "lqr"):
        r = synthesize(d, af, model=model)
        ml = paper.metrics(*paper.linear_step(model, r.K))
        mn = paper.metrics(*paper.nonlinear_step(plant, r.K))
        acl = model.Abar - model.Bu @ r.K
        sig = cert.sigma_max(acl, model.Bw, zi.C + zi.D @ r.K, 0.01)

        def f(v):
            return "-" if v is None else f"{v:.4g}"

        print(
            f"| {d} | {f(r.bounds['h2'])} | {r.achieved['h2']:.4g} | {f(r.bounds['hinf'])} "
            f"| {r.achieved['hinf']:.4g} | {sig:.4g} | {r.poles.real.max():.3g} "
            f"| {ml['rise_s']:.2f} / {mn['rise_s']:.2f} "
            f"| {ml['settle_s']:.2f} / {mn['settle_s']:.2f} "
            f"| {ml['rms_rate']:.3f} / {mn['rms_rate']:.3f} "
            f"| {ml['swing_rad']:.3f} / {mn['swing_rad']:.3f} | {mn['final_m']:.2g} "
            f"| {mn['omega_min']:.0f}..{mn['omega_max']:.0f} |",
            flush=True,
        )


#: Boxes with 1, 2, 4 and 8 vertices (issue 16): nominal, rotor lag only, + payload mass, all.
VERTEX_BOXES = {
    1: dict(payload_mass_scale=(1.0, 1.0), cable_length_scale=(1.0, 1.0), rotor_lag_s=(0.03, 0.03)),
    2: dict(payload_mass_scale=(1.0, 1.0), cable_length_scale=(1.0, 1.0), rotor_lag_s=(0.01, 0.06)),
    4: dict(payload_mass_scale=(0.5, 1.5), cable_length_scale=(1.0, 1.0), rotor_lag_s=(0.01, 0.06)),
    8: dict(payload_mass_scale=(0.5, 1.5), cable_length_scale=(0.7, 1.3), rotor_lag_s=(0.01, 0.06)),
}


def vertices_table(counts: list[int], designs: list[str]) -> None:
    """Time of the robust synthesis (designs/robust.toml) per number of vertices."""
    import dataclasses

    from quadpayload.bridge.control.design import RobustBox, load_design_config
    from quadpayload.bridge.control.flight_designs import DESIGN_DIR
    from quadpayload.bridge.control.robust import synthesize_augmented

    af = Airframe.from_file()
    base = load_design_config(DESIGN_DIR / "robust.toml")
    print(f"load average (1, 5, 15 min): {os.getloadavg()}, cpus: {os.cpu_count()}")
    print(
        f"{'design':<7}{'vertices':>9}{'wall s':>9}{'cpu s':>8}{'solve s':>9}{'margins s':>10}"
        "  status / bounds / margins"
    )
    for design in designs:
        for n in counts:
            cfg = dataclasses.replace(base, robust=RobustBox(**VERTEX_BOXES[n]))
            c0, t0 = time.process_time(), time.perf_counter()
            try:
                res = synthesize_augmented(design, af, cfg)
                m = res.margins
                b = {k: "-" if v is None else f"{v:.4g}" for k, v in res.bounds.items()}
                note = (
                    f"{res.solver['status']} / h2 {b['h2']} hinf {b['hinf']} / lag "
                    f"{m['rotor_lag_s'] * 1e3:.0f} ms delay {m['delay_s'] * 1e3:.1f} ms disk "
                    f"{m['disk_gain_db']:.1f} dB {m['disk_phase_deg']:.0f} deg"
                )
                solve, mt = res.solver["solve_s"], m["time_s"]
            except SynthesisError as exc:
                solve, mt, note = np.nan, np.nan, f"refused: {str(exc)[:90]}"
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            print(
                f"{design:<7}{n:>9}{wall:>9.2f}{cpu:>8.2f}{solve:>9.2f}{mt:>10.2f}  {note}",
                flush=True,
            )


def robust_table() -> None:
    """Nominal (paper) against robust designs on a lagging, delayed airframe (docs table)."""
    from quadpayload.bridge.analysis import metrics
    from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
    from quadpayload.bridge.control.augmented_law import make_law
    from quadpayload.bridge.control.design import Augmentation, RobustBox
    from quadpayload.bridge.control.errors import CertificateFailedError
    from quadpayload.bridge.control.flight_designs import shipped_gains
    from quadpayload.bridge.control.law import LawConfig
    from quadpayload.bridge.control.prefilter import Prefilter, PrefilteredLaw
    from quadpayload.bridge.control.reference import StepReference
    from quadpayload.bridge.control.robust import certify_margins
    from quadpayload.sim.plant.model import Plant

    af = Airframe.from_file()
    plant = Plant.from_airframe(af)
    real = Augmentation(rotor_lag_s=0.03, delay_s=0.004, control_rate_hz=250.0)
    rows = []
    for name in ("h2", "hinf", "mixed", "lqr"):
        res = synthesize(name, af)
        rows.append((name, np.hstack([res.K, np.zeros((4, 8))]), res.achieved, None))
    rm = shipped_gains("robust-mixed", af)
    rows.append(("robust-mixed", rm.K, rm.achieved, rm.bounds))
    print(
        "plant: rotor lag 30 ms, loop delay 4 ms, law at 250 Hz (hold 2 ms); nominal gains "
        "run without rotor states; robust-mixed with its rotor observer"
    )
    print(
        f"{'design':<13}{'lag ms':>7}{'delay ms':>9}{'disk dB':>8}{'deg':>6}{'all dB':>7}"
        f"{'all deg':>8}{'box max re':>11}{'over %':>7}{'settle s':>9}{'over pf %':>10}"
        f"{'settle pf s':>12}{'H2':>8}{'Hinf':>8}"
    )
    for name, K, ach, _ in rows:
        try:
            m = certify_margins(K, real, af, RobustBox())
        except CertificateFailedError as exc:
            m = {"error": str(exc)}
        step = []
        for pf in (False, True):
            law = make_law(K, real, LawConfig(omega_max_rad_s=af.omega_max_rad_s))
            if pf:
                law = PrefilteredLaw(law, Prefilter.for_airframe(af))
            ref = StepReference(plant)
            try:
                tr = simulate(plant, law, ref, SimConfig(motor_lag_s=0.03, loop_delay_s=0.004))
                target = np.array(ref.target_m)
                err = np.linalg.norm(tr.position_m - target, axis=1)
                over = metrics.overshoot(metrics.step_progress(tr.position_m, np.zeros(3), target))
                settle = metrics.settling_time(tr.t_s, err, 0.05 * np.linalg.norm(target))
                step += [100 * over, settle]
            except Exception:  # noqa: BLE001 - a diverging run is a result here
                step += [np.nan, np.nan]
        if "error" in m:
            print(f"{name:<13}  {m['error'][:80]}  step {step}")
            continue
        f = lambda v: np.nan if v is None else v  # noqa: E731
        print(
            f"{name:<13}{m['rotor_lag_s'] * 1e3:>7.0f}{m['delay_s'] * 1e3:>9.1f}"
            f"{f(m['disk_gain_db']):>8.2f}{m['disk_phase_deg']:>6.1f}"
            f"{f(m['disk_all_at_once']['gain_db']):>7.2f}{m['disk_all_at_once']['phase_deg']:>8.1f}"
            f"{m['grid']['max_real_part']:>11.3f}{step[0]:>7.1f}{f(step[1]):>9.2f}{step[2]:>10.1f}"
            f"{f(step[3]):>12.2f}{ach['h2']:>8.4f}{ach['hinf']:>8.4f}",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--behaviour", action="store_true", help="print the Section 4 table")
    ap.add_argument(
        "--vertices", help="robust synthesis time for these vertex counts, e.g. 1,2,4,8"
    )
    ap.add_argument(
        "--robust-table",
        action="store_true",
        help="margins and lagging-plant step of the nominal and robust designs",
    )
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--designs", default="h2,hinf,mixed,lqr")
    ap.add_argument("--levers", default="default,full,split,cold,unscaled,naive,scs,qdldl,refine")
    args = ap.parse_args()
    if args.behaviour:
        behaviour_table()
        return
    if args.vertices:
        vertices_table([int(v) for v in args.vertices.split(",")], args.designs.split(","))
        return
    if args.robust_table:
        robust_table()
        return
    af = Airframe.paper()
    model = extended_model(af)
    cfg = DesignConfig()
    synthesize("lqr", af, model=model)  # warm up numba / imports outside the timings
    print(f"load average (1, 5, 15 min): {os.getloadavg()}, cpus: {os.cpu_count()}")
    print(
        f"{'design':<7}{'lever':<10}{'median s':>10}{'cpu s':>8}{'canon s':>10}{'solve s':>10}"
        f"{'runs':>6}  status / cond(X) / achieved"
    )
    for design in args.designs.split(","):
        for lever in args.levers.split(","):
            if design == "lqr" and lever != "default":
                continue
            rows = []
            note = ""
            saved_opts = dict(lmi_problem.CLARABEL_OPTS)
            if lever == "qdldl":
                lmi_problem.CLARABEL_OPTS.clear()
            elif lever == "refine":
                lmi_problem.CLARABEL_OPTS["iterative_refinement_enable"] = True
            for k in range(args.repeat + 1):
                c0 = time.process_time()
                t0 = time.perf_counter()
                try:
                    if lever == "naive":
                        canon, solve, status = naive_solve(design, model, cfg, cfg.mixed_gamma)
                        note = status
                    else:
                        res = synthesize(
                            design,
                            af,
                            cfg,
                            model=model,
                            solver="SCS" if lever == "scs" else "CLARABEL",
                            scale=lever != "unscaled",
                            reuse=lever != "cold",
                            structure=lever == "split",
                            decouple=lever != "full",
                        )
                        canon, solve = res.solver["canonicalize_s"], res.solver["solve_s"]
                        bnd = {k: "-" if v is None else f"{v:.6g}" for k, v in res.bounds.items()}
                        note = (
                            f"{res.solver['status']} / {res.solver['cond_X']:.2g} / "
                            f"{res.solver.get('structure', '-')} / bound h2 {bnd['h2']} "
                            f"hinf {bnd['hinf']} / achieved h2 {res.achieved['h2']:.4g} "
                            f"hinf {res.achieved['hinf']:.4g}"
                        )
                except SynthesisError as exc:
                    canon, solve, note = np.nan, np.nan, f"refused: {str(exc)[:70]}"
                wall = time.perf_counter() - t0
                cpu = time.process_time() - c0
                if k > 0 or lever not in (
                    "default",
                    "full",
                    "split",
                    "unscaled",
                    "scs",
                    "qdldl",
                    "refine",
                ):
                    rows.append((wall, cpu, canon, solve))  # first cached run builds the cache
            lmi_problem.CLARABEL_OPTS.update(saved_opts)
            med = [statistics.median(r[i] for r in rows) for i in range(4)]
            print(
                f"{design:<7}{lever:<10}{med[0]:>10.3f}{med[1]:>8.3f}{med[2]:>10.3f}{med[3]:>10.3f}"
                f"{len(rows):>6}  {note}",
                flush=True,
            )


if __name__ == "__main__":
    main()
