"""What a campaign's table says: success rate with its interval, where runs fail, figures.

Pure functions of the rows (:func:`summarize`, :func:`bins`, :func:`influence`,
:func:`worst_runs`, :func:`compare`) and the writers of ``summary.json``, ``report.md`` and
the figures. The interval is the Wilson score interval at 95 % from
:meth:`scipy.stats.binomtest(...).proportion_ci`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import binomtest

from quadpayload.bridge.analysis.campaign.run import FAILURES, OUTCOMES

#: Bins per parameter in the "success by parameter" table and figure.
N_BINS = 5
#: Worst runs listed with their replay command.
N_WORST = 10


def success_ci(succeeded: int, runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of the success rate; (0, 1) with no runs."""
    if runs == 0:
        return (0.0, 1.0)
    ci = binomtest(int(succeeded), int(runs)).proportion_ci(confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """runs, succeeded, success_rate, success_ci and the failures by reason."""
    n = len(rows)
    k = sum(1 for r in rows if r["success"])
    reasons: dict[str, int] = {}
    for r in rows:
        if not r["success"]:
            reasons[r["failure"]] = reasons.get(r["failure"], 0) + 1
    return {
        "runs": n,
        "succeeded": k,
        "success_rate": (k / n) if n else None,
        "success_ci": list(success_ci(k, n)),
        "failures": dict(sorted(reasons.items(), key=lambda kv: -kv[1])),
    }


def bins(
    rows: list[dict[str, Any]], name: str, lo: float, hi: float, n_bins: int = N_BINS
) -> list[dict[str, Any]]:
    """Success per equal-width bin of parameter ``name`` over [lo, hi]."""
    edges = np.linspace(lo, hi, n_bins + 1)
    out = []
    values = np.array([r[name] for r in rows], dtype=float)
    ok = np.array([bool(r["success"]) for r in rows])
    for i in range(n_bins):
        last = i == n_bins - 1
        sel = (values >= edges[i]) & ((values <= edges[i + 1]) if last else (values < edges[i + 1]))
        n, k = int(sel.sum()), int(ok[sel].sum())
        out.append({
            "low": float(edges[i]), "high": float(edges[i + 1]), "runs": n, "succeeded": k,
            "success_rate": (k / n) if n else None, "success_ci": list(success_ci(k, n)),
        })  # fmt: skip
    return out


def influence(binned: list[dict[str, Any]]) -> float:
    """Spread (max - min) of the binned success rates: how much the parameter matters."""
    rates = [b["success_rate"] for b in binned if b["success_rate"] is not None]
    return float(max(rates) - min(rates)) if len(rates) > 1 else 0.0


def _badness(row: dict[str, Any]) -> tuple:
    err = row["final_error_m"]
    return (bool(row["success"]), -(math.inf if math.isnan(err) else err))


def worst_runs(rows: list[dict[str, Any]], n: int = N_WORST) -> list[dict[str, Any]]:
    """Failed runs first, then by the largest final error (a diverged run counts as inf)."""
    return sorted(rows, key=_badness)[:n]


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _pct(rate: float | None, ci: list[float]) -> str:
    if rate is None:
        return "n/a"
    return f"{100 * rate:.1f} % [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def figures(
    rows: list[dict[str, Any]], box: list[list], binned: dict[str, list], top2: list[str],
    out_dir: Path,
) -> list[tuple[str, str]]:  # fmt: skip
    """success_vs_parameters.png, outcomes.png, scatter.png; returns (file, caption)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    varied = [(n, lo, hi) for n, lo, hi in box if hi > lo]
    if varied:
        cols = 3
        nrows = math.ceil(len(varied) / cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(11, 3.0 * nrows), squeeze=False)
        for ax, (name, _, _) in zip(axes.flat, varied, strict=False):
            b = [x for x in binned[name] if x["runs"]]
            mid = [(x["low"] + x["high"]) / 2 for x in b]
            rate = np.array([x["success_rate"] for x in b])
            lo_err = rate - np.array([x["success_ci"][0] for x in b])
            hi_err = np.array([x["success_ci"][1] for x in b]) - rate
            ax.errorbar(
                mid, 100 * rate, yerr=100 * np.vstack([lo_err, hi_err]), fmt="o-", capsize=3
            )
            ax.set_ylim(-5, 105)
            ax.set_xlabel(name)
            ax.set_ylabel("success [%]")
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(varied) :]:
            ax.set_visible(False)
        fig.suptitle("Success rate per parameter bin (95 % Wilson intervals)")
        # Fixed margins: tight_layout would draw each figure twice (as in paper.py).
        fig.subplots_adjust(left=0.07, right=0.98, bottom=0.08, top=0.93, wspace=0.3, hspace=0.45)
        fig.savefig(out_dir / "success_vs_parameters.png", dpi=90)
        plt.close(fig)
        files.append(("success_vs_parameters.png", "Success vs each parameter"))

    shown = [o for o in OUTCOMES if o != "slack_events"]
    fig, axes = plt.subplots(2, 4, figsize=(13, 5.5))
    for ax, name in zip(axes.flat, shown, strict=False):
        v = np.array([r[name] for r in rows], dtype=float)
        v = v[np.isfinite(v)]
        if v.size:
            ax.hist(v, bins=30, color="tab:blue", alpha=0.8)
        ax.set_xlabel(name)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(shown) :]:
        ax.set_visible(False)
    fig.suptitle("Outcomes (finite values; failed runs included)")
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.1, top=0.9, wspace=0.3, hspace=0.4)
    fig.savefig(out_dir / "outcomes.png", dpi=90)
    plt.close(fig)
    files.append(("outcomes.png", "Outcome histograms"))

    if len(top2) == 2:
        a, b = top2
        ok = np.array([bool(r["success"]) for r in rows])
        xa = np.array([r[a] for r in rows], dtype=float)
        xb = np.array([r[b] for r in rows], dtype=float)
        fig, ax = plt.subplots(figsize=(6.5, 5))
        ax.scatter(xa[ok], xb[ok], s=10, c="tab:green", label="success")
        ax.scatter(xa[~ok], xb[~ok], s=12, c="tab:red", marker="x", label="failure")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.legend(loc="best")
        ax.grid(alpha=0.3)
        ax.set_title("The two most influential parameters")
        fig.subplots_adjust(left=0.14, right=0.97, bottom=0.11, top=0.92)
        fig.savefig(out_dir / "scatter.png", dpi=90)
        plt.close(fig)
        files.append(("scatter.png", f"Success over {a} and {b}"))
    return files


def error_correlation(rows: list[dict[str, Any]], name: str) -> float:
    """|Spearman rank correlation| of a parameter with the final error (a run that broke
    down counts as the largest error): the tie-break when success rates do not differ."""
    from scipy.stats import spearmanr

    x = np.array([r[name] for r in rows], dtype=float)
    e = np.array([r["final_error_m"] for r in rows], dtype=float)
    e = np.where(np.isfinite(e), e, np.inf)
    if len(rows) < 3 or np.ptp(x) == 0:
        return 0.0
    e = np.argsort(np.argsort(e, kind="stable"), kind="stable").astype(float)  # ranks, inf ok
    rho = spearmanr(x, e).statistic
    return 0.0 if not np.isfinite(rho) else float(abs(rho))


def analyse(rows: list[dict[str, Any]], box: list[list]) -> dict[str, Any]:
    """Bins and influence of every varied parameter, the most influential first (ranked by
    the spread of binned success rates, then by :func:`error_correlation`)."""
    binned = {n: bins(rows, n, lo, hi) for n, lo, hi in box if hi > lo}
    infl = {n: influence(b) for n, b in binned.items()}
    corr = {n: error_correlation(rows, n) for n in binned}
    ranked = sorted(infl, key=lambda n: (-infl[n], -corr[n]))
    return {"bins": binned, "influence": infl, "error_correlation": corr, "ranked": ranked}


def render_report(
    definition: dict[str, Any], summary: dict[str, Any], analysis: dict[str, Any],
    worst: list[dict[str, Any]], files: list[tuple[str, str]], out_dir: Path,
) -> str:  # fmt: skip
    d = definition
    box = d["box"]
    lines = [
        f"# Campaign: {d['design']['label']} design, {summary['runs']} runs",
        "",
        f"Mission `{d['mission']['kind']}`, {d['sampler']} sampling with seed {d['seed']}, "
        f"state source `{d['state_source']}`; law at {d['sim']['control_rate_hz']:g} Hz, "
        f"physics at {d['sim']['physics_rate_hz']:g} Hz (RK4, hybrid cable). The gain is "
        "designed on the nominal airframe; every run flies a perturbed one.",
        "",
        f"**Success rate: {_pct(summary['success_rate'], summary['success_ci'])}** "
        f"(95 % Wilson interval; {summary['succeeded']} of {summary['runs']} runs).",
        "",
        "A run succeeds when the payload stays within "
        f"{d['criteria']['tolerance_m']:g} m of the reference over the last "
        f"{d['criteria']['settle_window_s']:g} s, the quad never tilts beyond "
        f"{math.degrees(d['criteria']['max_tilt_rad']):.0f} deg nor the payload strays "
        f"{d['criteria']['max_error_m']:g} m from the reference (the bridge's safety envelope, "
        f"which ends the run), and no rotor stays saturated longer than "
        f"{d['criteria']['max_saturation_s']:g} s.",
        "",
    ]
    pending = d.get("pending_parameters", {})
    if pending:
        lines += [
            "Not varied (their models are not in this tree yet): "
            + "; ".join(f"`{k}` needs {v}" for k, v in pending.items())
            + ".",
            "",
        ]
    if summary["failures"]:
        lines += ["## Failures by reason", "", "| reason | runs | meaning |", "|---|---|---|"]
        for reason, count in summary["failures"].items():
            lines.append(f"| {reason} | {count} | {FAILURES.get(reason, '')} |")
        lines.append("")
    lines += ["## The box", "", "| parameter | low | high |", "|---|---|---|"]
    for name, lo, hi in box:
        lines.append(f"| {name} | {lo:.4g} | {hi:.4g} |" + ("" if hi > lo else " (held)"))
    lines += ["", "## Success by parameter bin", ""]
    ranked = analysis["ranked"]
    lines.append(
        "Parameters in order of influence (the spread of the binned success rates; ties by "
        "the rank correlation with the final error): "
        + ", ".join(
            f"{n} ({100 * analysis['influence'][n]:.0f} points, |rho| "
            f"{analysis['error_correlation'][n]:.2f})"
            for n in ranked
        )
        + "."
    )
    lines.append("")
    for name in ranked:
        lines += [f"**{name}**", "", "| bin | runs | success |", "|---|---|---|"]
        for b in analysis["bins"][name]:
            lines.append(
                f"| {b['low']:.4g} .. {b['high']:.4g} | {b['runs']} | "
                f"{_pct(b['success_rate'], b['success_ci'])} |"
            )
        lines.append("")
    lines += ["## Worst runs", "", "| run | failure | final error [m] | peak tilt [rad] | "
              "parameters | replay |", "|---|---|---|---|---|---|"]  # fmt: skip
    names = [n for n, lo, hi in box if hi > lo]
    for r in worst:
        params = ", ".join(f"{n} {r[n]:.3g}" for n in names)
        lines.append(
            f"| {r['run_id']} | {r['failure'] or 'none'} | {_fmt(r['final_error_m'])} | "
            f"{_fmt(r['peak_tilt_rad'])} | {params} | "
            f"`quadpayload campaign --replay {out_dir} {r['run_id']}` |"
        )
    lines += ["", "## Figures", ""]
    for name, caption in files:
        lines += [f"![{caption}]({name})", ""]
    lines += [
        "## Where it ran",
        "",
        f"{summary['runs']} runs in {summary['wall_s']:.1f} s of wall time "
        f"({summary['runs'] / max(summary['wall_s'], 1e-9):.1f} runs/s) over "
        f"{len(d.get('sessions', []))} session(s); last scheduler {summary['scheduler']} with "
        f"{summary['workers']} worker(s).",
        "",
    ]
    return "\n".join(lines)


def compare(
    rows_a: list[dict[str, Any]], rows_b: list[dict[str, Any]], box: list[list]
) -> dict[str, Any]:
    """Two designs on the same samples: rates, paired counts and the binned rates of both."""
    by_a = {r["run_id"]: r for r in rows_a}
    by_b = {r["run_id"]: r for r in rows_b}
    common = sorted(set(by_a) & set(by_b))
    pa = [by_a[i] for i in common]
    pb = [by_b[i] for i in common]
    both = sum(1 for a, b in zip(pa, pb, strict=True) if a["success"] and b["success"])
    only_a = sum(1 for a, b in zip(pa, pb, strict=True) if a["success"] and not b["success"])
    only_b = sum(1 for a, b in zip(pa, pb, strict=True) if b["success"] and not a["success"])
    # Exact McNemar test on the discordant pairs: do the designs differ on these samples?
    disc = only_a + only_b
    p_value = float(binomtest(only_a, disc).pvalue) if disc else 1.0
    return {
        "runs": len(common),
        "a": summarize(pa),
        "b": summarize(pb),
        "both_succeed": both,
        "only_a": only_a,
        "only_b": only_b,
        "neither": len(common) - both - only_a - only_b,
        "mcnemar_p": p_value,
        "bins": {
            n: {"a": bins(pa, n, lo, hi), "b": bins(pb, n, lo, hi)} for n, lo, hi in box if hi > lo
        },
    }


def render_compare(cmp: dict[str, Any], label_a: str, label_b: str) -> str:
    a, b = cmp["a"], cmp["b"]
    lines = [
        f"# {label_a} vs {label_b} on the same {cmp['runs']} samples",
        "",
        "| | success | 95 % interval |",
        "|---|---|---|",
        *(
            f"| {label} | {x['succeeded']} / {x['runs']} | "
            f"{_pct(x['success_rate'], x['success_ci'])} |"
            for label, x in ((label_a, a), (label_b, b))
        ),
        "",
        f"Both succeed on {cmp['both_succeed']}, only {label_a} on {cmp['only_a']}, only "
        f"{label_b} on {cmp['only_b']}, neither on {cmp['neither']} (exact McNemar p = "
        f"{cmp['mcnemar_p']:.3g}).",
        "",
        "| parameter | bin | " + label_a + " | " + label_b + " |",
        "|---|---|---|---|",
    ]
    for name, both in cmp["bins"].items():
        for ba, bb in zip(both["a"], both["b"], strict=True):
            lines.append(
                f"| {name} | {ba['low']:.4g} .. {ba['high']:.4g} | "
                f"{_pct(ba['success_rate'], ba['success_ci'])} | "
                f"{_pct(bb['success_rate'], bb['success_ci'])} |"
            )
    return "\n".join(lines) + "\n"
