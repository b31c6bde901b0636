"""The paper's Section 4, reproduced: step test with the H2, H-infinity and mixed designs,
Figs. 3-7, the star trajectory, a Markdown report and ``metrics.json``.

:func:`run_experiment` does the computing (no files); :func:`write_outputs` writes the
figures (matplotlib, Agg backend), ``report.md`` and ``metrics.json``; :func:`run_paper`
does both. Progress goes to a callback (the command line prints it on stderr).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadpayload.bridge.analysis.closed_loop import SimConfig, Trajectory, simulate
from quadpayload.bridge.analysis.metrics import (
    StepMetrics,
    TrackingMetrics,
    output_norm,
    singular_values,
    step_metrics,
    tracking_metrics,
)
from quadpayload.bridge.control.law import LawConfig, TrackingLaw
from quadpayload.bridge.control.reference import StarReference, StepReference
from quadpayload.firmware_params import Airframe, atomic_write_text
from quadpayload.sim.plant.model import Plant
from quadpayload.sim.plant.state import ALPHA, BETA, EULER_ANGLES, PAYLOAD_POSITION, XP, YP

log = logging.getLogger(__name__)

#: The three designs of the paper's Section 4, in plotting order.
DESIGNS: tuple[str, ...] = ("h2", "hinf", "mixed")
LABELS = {"h2": "H$_2$", "hinf": "H$_\\infty$", "mixed": "H$_2$/H$_\\infty$ mixed", "lqr": "LQR"}
PLAIN_LABELS = {"h2": "H2", "hinf": "Hinf", "mixed": "mixed", "lqr": "LQR"}
COLORS = {"h2": "tab:blue", "hinf": "tab:red", "mixed": "tab:green", "lqr": "tab:gray"}
#: Frequency of the low-frequency singular value reported in metrics.json, rad/s.
LOWFREQ_RAD_S = 0.01


@dataclass(frozen=True)
class PaperConfig:
    """What the experiment runs.

    Attributes
    ----------
    target_m, start_m
        The step (paper: (0, 0, 0) to (-1, 1, 1), paper frame, z up), m.
    sim
        Rates and disturbances of the step runs (default: 20 s, 1 kHz physics, 250 Hz law).
    star_design
        Design that flies the star.
    star_radius_m, star_segment_s, star_hold_s
        Star geometry and timing (see :class:`quadpayload.bridge.control.reference.StarReference`).
    frequencies_rad_s
        Range (lo, hi) and number of points of the Fig. 7 frequency grid.
    """

    target_m: tuple[float, float, float] = (-1.0, 1.0, 1.0)
    start_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sim: SimConfig = field(default_factory=SimConfig)
    designs: tuple[str, ...] = DESIGNS
    star_design: str = "mixed"
    star_radius_m: float = 1.0
    star_segment_s: float = 3.0
    star_hold_s: float = 1.0
    frequencies_rad_s: tuple[float, float, int] = (1e-3, 1e3, 240)
    design_config: Any = (
        None  # quadpayload.bridge.control.design.DesignConfig; None: the synthesis defaults
    )


@dataclass
class DesignRun:
    """One design's gain, step trajectory and figures of merit."""

    design: str
    result: Any  # quadpayload.bridge.control.synthesis.DesignResult
    trajectory: Trajectory
    metrics: StepMetrics
    z2_norm: np.ndarray
    sv: np.ndarray
    lowfreq_sv: float


@dataclass
class StarRun:
    design: str
    reference: StarReference
    trajectory: Trajectory
    metrics: TrackingMetrics
    residual_m_s2: float


@dataclass
class Experiment:
    config: PaperConfig
    airframe: Airframe
    runs: dict[str, DesignRun]
    star: StarRun
    frequencies_rad_s: np.ndarray
    timings_s: dict[str, float]


Progress = Callable[[str], None]


def _noop(_: str) -> None:
    pass


def run_experiment(
    airframe: Airframe | None = None,
    config: PaperConfig | None = None,
    progress: Progress | None = None,
) -> Experiment:
    """Synthesize the designs, run the step for each and the star for one; no files.

    Raises
    ------
    quadpayload.bridge.control.synthesis.SynthesisError
        If a design cannot be synthesized (the message names what to relax).
    """
    from quadpayload.bridge.control.synthesis import synthesize
    from quadpayload.bridge.control.tracking import (
        closed_loop,
        closed_loop_output,
        extended_model,
        weighted_output,
    )

    airframe = airframe or Airframe.paper()
    config = config or PaperConfig()
    say = progress or _noop
    plant = Plant.from_airframe(airframe)
    model = extended_model(airframe)
    law_cfg = LawConfig(airframe.omega_max_rad_s)
    lo, hi, npts = config.frequencies_rad_s
    freqs = np.logspace(math.log10(lo), math.log10(hi), int(npts))
    timings: dict[str, float] = {}

    results = {}
    for d in dict.fromkeys((*config.designs, config.star_design)):
        say(f"synthesizing {PLAIN_LABELS.get(d, d)}")
        t0 = time.perf_counter()
        results[d] = synthesize(d, airframe, config.design_config, model=model)
        timings[f"synthesis_{d}"] = time.perf_counter() - t0

    # Both performance outputs with the same weights for every design, so the curves compare.
    design_cfg = results[config.designs[0]].design_config()
    z2_out = weighted_output(design_cfg.h2)
    zinf_out = weighted_output(design_cfg.hinf)
    step = StepReference(
        plant,
        target_m=config.target_m,
        start_m=config.start_m,
        duration_s=config.sim.duration_s,
    )
    runs: dict[str, DesignRun] = {}
    for d in config.designs:
        res = results[d]
        say(f"step test, {PLAIN_LABELS.get(d, d)}: {config.sim.duration_s:g} s simulated")
        t0 = time.perf_counter()
        traj = simulate(plant, TrackingLaw(res.K, law_cfg), step, config.sim)
        timings[f"step_{d}"] = time.perf_counter() - t0
        m = step_metrics(
            traj.t_s,
            traj.x,
            traj.omega_applied,
            traj.saturated,
            traj.du,
            np.asarray(config.start_m),
            np.asarray(config.target_m),
        )
        Acl = closed_loop(model, res.K)
        Ccl = closed_loop_output(zinf_out, res.K)
        sv = singular_values(Acl, model.Bw, Ccl, freqs)
        low = float(singular_values(Acl, model.Bw, Ccl, np.array([LOWFREQ_RAD_S]))[0, 0])
        runs[d] = DesignRun(
            d, res, traj, m, output_norm(traj.ebar, traj.du, z2_out.C, z2_out.D), sv, low
        )

    star_ref = StarReference(
        plant,
        radius_m=config.star_radius_m,
        segment_s=config.star_segment_s,
        hold_s=config.star_hold_s,
    )
    say(
        f"star trajectory, {PLAIN_LABELS.get(config.star_design)}: {star_ref.duration_s:g} s, "
        f"mean speed {star_ref.mean_speed_m_s:.2f} m/s"
    )
    t0 = time.perf_counter()
    star_sim = SimConfig(**{**asdict(config.sim), "duration_s": star_ref.duration_s})
    star_traj = simulate(
        plant, TrackingLaw(results[config.star_design].K, law_cfg), star_ref, star_sim
    )
    timings["star"] = time.perf_counter() - t0
    star = StarRun(
        config.star_design,
        star_ref,
        star_traj,
        tracking_metrics(
            star_traj.t_s,
            star_traj.position_m,
            star_traj.desired_position_m,
            star_traj.omega_applied,
            star_traj.saturated,
        ),
        star_ref.max_residual_m_s2(),
    )
    return Experiment(config, airframe, runs, star, freqs, timings)


# -- claims ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Claim:
    text: str
    holds: bool
    detail: str


def paper_claims(metrics: dict[str, dict[str, Any]]) -> list[Claim]:
    """The paper's qualitative Section 4 claims (and the issue's targets), checked on the
    metrics of :func:`metrics_dict`."""
    h2, hinf, mix = metrics["h2"], metrics["hinf"], metrics["mixed"]

    def num(v: Any) -> float:
        return math.nan if v is None else float(v)

    r2, ri, rm = (num(m["rise_time_s"]) for m in (h2, hinf, mix))
    t2, ti, tm = (m["rms_tilt_rate_rad_s"] for m in (h2, hinf, mix))
    s2, si, sm = (m["max_swing_rad"] for m in (h2, hinf, mix))
    l2, li, lm = (m["lowfreq_sv"] for m in (h2, hinf, mix))
    claims = [
        Claim(
            "H2 has the longest rise time",
            r2 > ri and r2 > rm,
            f"rise h2 {r2:.2f} s, hinf {ri:.2f} s, mixed {rm:.2f} s",
        ),
        Claim(
            "H-inf and mixed rise within 25 % of each other",
            abs(ri - rm) <= 0.25 * min(ri, rm),
            f"difference {abs(ri - rm):.2f} s vs 25 % = {0.25 * min(ri, rm):.2f} s",
        ),
        Claim(
            "RMS tilt rate: H2 lowest, H-inf highest, mixed between",
            t2 < tm < ti,
            f"h2 {t2:.4f}, mixed {tm:.4f}, hinf {ti:.4f} rad/s",
        ),
        Claim(
            "H-inf and mixed swing more than H2",
            si > s2 and sm > s2,
            f"max swing h2 {s2:.4f}, hinf {si:.4f}, mixed {sm:.4f} rad",
        ),
        Claim(
            "mixed low-frequency singular value within 2x of H-inf and below H2",
            lm <= 2 * li and li <= 2 * lm and lm < l2,
            f"sigma_max at {LOWFREQ_RAD_S} rad/s: h2 {l2:.4g}, hinf {li:.4g}, mixed {lm:.4g}",
        ),
    ]
    for d, m in (("h2", h2), ("hinf", hinf), ("mixed", mix)):
        claims.append(
            Claim(
                f"{PLAIN_LABELS[d]} within 2 cm of the target at the end, no saturation",
                m["final_error_m"] < 0.02 and m["saturation_time_s"] == 0.0,
                f"final error {m['final_error_m'] * 100:.2f} cm, "
                f"saturated {m['saturation_time_s']:.3f} s",
            )
        )
    st = num(mix["settling_time_s"])
    claims.append(
        Claim("mixed settles (5 %) in at most 6 s", st <= 6.0, f"settling time {st:.2f} s")
    )
    star = metrics.get("star")
    if star is not None:
        claims.append(
            Claim(
                "star tracked with RMS error below 10 cm",
                star["rms_error_m"] < 0.10,
                f"RMS {star['rms_error_m'] * 100:.2f} cm at mean speed "
                f"{star['mean_speed_m_s']:.2f} m/s",
            )
        )
    return claims


def metrics_dict(exp: Experiment) -> dict[str, Any]:
    """The contents of metrics.json."""
    out: dict[str, Any] = {}
    for d, run in exp.runs.items():
        m = run.metrics.to_dict()
        m["lowfreq_sv"] = run.lowfreq_sv
        m["lowfreq_rad_s"] = LOWFREQ_RAD_S
        m["achieved_h2"] = run.result.achieved.get("h2")
        m["achieved_hinf"] = run.result.achieved.get("hinf")
        m["slowest_pole_real"] = float(np.max(np.real(run.result.poles)))
        out[d] = m
    s = exp.star
    out["star"] = {
        "design": s.design,
        **s.metrics.to_dict(),
        "mean_speed_m_s": s.reference.mean_speed_m_s,
        "peak_speed_m_s": s.reference.peak_speed_m_s,
        "peak_acceleration_m_s2": s.reference.peak_acceleration_m_s2,
        "radius_m": s.reference.radius_m,
        "segment_s": s.reference.segment_s,
        "duration_s": s.reference.duration_s,
        "feedforward_residual_m_s2": s.residual_m_s2,
    }
    c = exp.config
    out["setup"] = {
        "start_m": list(c.start_m),
        "target_m": list(c.target_m),
        "sim": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(c.sim).items()},
        "airframe_hash": exp.airframe.params_hash(),
    }
    out["claims"] = [asdict(cl) for cl in paper_claims(out)]
    out["timings_s"] = dict(exp.timings_s)
    return out


# -- figures and report -------------------------------------------------------------------


def _figures(exp: Experiment, out_dir: Path) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: dict[str, str] = {}

    def save(fig: Any, name: str, **margins: float) -> None:
        # Fixed margins: tight_layout would draw every figure twice (half the plotting time).
        fig.subplots_adjust(**{"left": 0.12, "right": 0.97, "bottom": 0.09, "top": 0.92, **margins})
        fig.savefig(out_dir / name, dpi=100)
        plt.close(fig)
        files[name] = name

    runs = exp.runs
    target = exp.config.target_m

    def thin(a: np.ndarray) -> np.ndarray:
        # About 1000 points per line: finer than the figure's pixels, a third of the time.
        return a[:: max(1, len(a) // 1000)]

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for i, (ax, idx, name) in enumerate(
        zip(axes, PAYLOAD_POSITION, ("$x_P$", "$y_P$", "$z_P$"), strict=True)
    ):
        for d, r in runs.items():
            ax.plot(
                thin(r.trajectory.t_s),
                thin(r.trajectory.x[:, idx]),
                color=COLORS[d],
                label=LABELS[d],
            )
        ax.axhline(target[i], color="k", lw=0.8, ls=":")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Fig. 3: payload position")
    save(fig, "fig3_position.png")

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, idx, name in zip(axes, EULER_ANGLES, ("$\\phi$", "$\\theta$", "$\\psi$"), strict=True):
        for d, r in runs.items():
            ax.plot(
                r.trajectory.t_s,
                np.degrees(r.trajectory.x[:, idx]),
                color=COLORS[d],
                label=LABELS[d],
            )
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Fig. 4: attitude of the quadcopter")
    save(fig, "fig4_attitude.png")

    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for ax, name, f in (
        (axes[0], "$\\alpha - \\pi/2$", lambda x: x[:, ALPHA] - math.pi / 2),
        (axes[1], "$\\beta$", lambda x: x[:, BETA]),
    ):
        for d, r in runs.items():
            ax.plot(
                r.trajectory.t_s, np.degrees(f(r.trajectory.x)), color=COLORS[d], label=LABELS[d]
            )
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Fig. 5: swing angles of the cable")
    save(fig, "fig5_swing.png")

    fig, ax = plt.subplots(figsize=(7, 3.8))
    for d, r in runs.items():
        ax.plot(thin(r.trajectory.t_s), thin(r.z2_norm), color=COLORS[d], label=LABELS[d])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("$\\|z_2(t)\\|$")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best")
    ax.set_title("Fig. 6: H$_2$ performance output (same weights for all designs)")
    save(fig, "fig6_h2_performance.png", bottom=0.14, top=0.9)

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for d, r in runs.items():
        # Directions w cannot reach (e.g. yaw torque noise on z_inf) give rounding-level
        # singular values; they are not drawn.
        floor = 1e-9 * float(np.max(r.sv))
        ax.loglog(exp.frequencies_rad_s, r.sv[:, 0], color=COLORS[d], label=LABELS[d])
        for k in range(1, r.sv.shape[1]):
            sk = np.where(r.sv[:, k] > floor, r.sv[:, k], np.nan)
            if np.any(np.isfinite(sk)):
                ax.loglog(exp.frequencies_rad_s, sk, color=COLORS[d], ls="--", lw=0.8)
    ax.axvline(LOWFREQ_RAD_S, color="k", lw=0.6, ls=":")
    ax.set_xlabel("$\\omega$ [rad/s]")
    ax.set_ylabel("$\\sigma(T_{z_\\infty w}(j\\omega))$")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", title="solid: largest, dashed: the others")
    ax.set_title("Fig. 7: singular values from w to $z_\\infty$")
    save(fig, "fig7_singular_values.png", bottom=0.13, top=0.91)

    s = exp.star
    tr = s.trajectory
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.3))
    ax1.plot(thin(tr.x_d[:, XP]), thin(tr.x_d[:, YP]), "k:", label="reference")
    ax1.plot(thin(tr.x[:, XP]), thin(tr.x[:, YP]), color=COLORS.get(s.design, "k"), label="payload")
    ax1.set_aspect("equal")
    ax1.set_xlabel("$x_P$ [m] (north)")
    ax1.set_ylabel("$y_P$ [m] (west)")
    ax1.legend(loc="best")
    ax1.grid(alpha=0.3)
    err = np.linalg.norm(tr.position_m - tr.desired_position_m, axis=1)
    ax2.plot(thin(tr.t_s), thin(err * 100), color=COLORS.get(s.design, "k"))
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("payload position error [cm]")
    ax2.grid(alpha=0.3)
    fig.suptitle(
        f"Star trajectory, {PLAIN_LABELS.get(s.design)} design, mean speed "
        f"{s.reference.mean_speed_m_s:.2f} m/s (peak {s.reference.peak_speed_m_s:.2f} m/s)"
    )
    save(fig, "star.png", left=0.08, bottom=0.12, top=0.88, wspace=0.3)
    return files


def _fmt(v: Any, scale: float = 1.0, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    return f"{v * scale:.{digits}g}"


def render_report(metrics: dict[str, Any], files: dict[str, str]) -> str:
    """report.md from the metrics and figure names."""
    designs = [d for d in DESIGNS if d in metrics]
    setup = metrics["setup"]
    sim = setup["sim"]
    rows = [
        ("10-90 % rise time [s]", "rise_time_s", 1.0),
        ("5 % settling time [s]", "settling_time_s", 1.0),
        ("overshoot [%]", "overshoot", 100.0),
        ("peak tilt rate [rad/s]", "peak_tilt_rate_rad_s", 1.0),
        ("RMS tilt rate [rad/s]", "rms_tilt_rate_rad_s", 1.0),
        ("peak alpha - pi/2 [deg]", "max_alpha_swing_rad", 180 / math.pi),
        ("peak beta [deg]", "max_beta_swing_rad", 180 / math.pi),
        ("peak cable angle from vertical [deg]", "max_swing_rad", 180 / math.pi),
        ("peak rotor speed [rad/s]", "max_rotor_rad_s", 1.0),
        ("minimum rotor speed [rad/s]", "min_rotor_rad_s", 1.0),
        ("time in saturation [s]", "saturation_time_s", 1.0),
        ("control effort, integral of abs(K ebar)^2 [rad^2/s]", "control_effort_rad2_s", 1.0),
        ("final error [cm]", "final_error_m", 100.0),
        ("largest singular value of T_zinf,w at 0.01 rad/s", "lowfreq_sv", 1.0),
        ("achieved H2 norm (design weights)", "achieved_h2", 1.0),
        ("achieved H-inf norm (design weights)", "achieved_hinf", 1.0),
        ("slowest closed-loop pole, real part [1/s]", "slowest_pole_real", 1.0),
    ]
    lines = [
        "# Section 4 of the paper, reproduced on the nonlinear model",
        "",
        f"Step of the payload from {tuple(setup['start_m'])} to {tuple(setup['target_m'])} m "
        "(paper frame, z up), starting in hover, with the H2, H-infinity and mixed "
        f"H2/H-infinity gains. Nonlinear plant, RK4 at {sim['physics_rate_hz']:g} Hz; law at "
        f"{sim['control_rate_hz']:g} Hz with zero-order hold; {sim['duration_s']:g} s; motor "
        f"lag {sim['motor_lag_s']:g} s; input noise {sim['noise_std_rad_s']:g} rad/s "
        f"(seed {sim['seed']}); wind {tuple(sim['wind_force_n'])} N.",
        "",
        "## Step metrics",
        "",
        "| metric | " + " | ".join(PLAIN_LABELS[d] for d in designs) + " |",
        "|---|" + "---|" * len(designs),
    ]
    for label, key, scale in rows:
        lines.append(
            f"| {label} | " + " | ".join(_fmt(metrics[d].get(key), scale) for d in designs) + " |"
        )
    star = metrics["star"]
    lines += [
        "",
        "## Star trajectory",
        "",
        f"A pentagram of radius {star['radius_m']:g} m in the horizontal plane z = 1 m, flown "
        f"rest-to-rest along its edges ({star['segment_s']:g} s each, C^6 time scaling), with "
        f"the {PLAIN_LABELS.get(star['design'])} gain. Mean speed on the path "
        f"**{star['mean_speed_m_s']:.2f} m/s**, peak speed {star['peak_speed_m_s']:.2f} m/s, "
        f"peak acceleration {star['peak_acceleration_m_s2']:.2f} m/s^2. The feed-forward comes "
        "from the model by inverse dynamics (largest acceleration residual "
        f"{star['feedforward_residual_m_s2']:.2g} SI units, from the arm-tip horizontal forces).",
        "",
        "| RMS error [cm] | peak error [cm] | final error [cm] | rotor min / max [rad/s] | "
        "time in saturation [s] |",
        "|---|---|---|---|---|",
        f"| {_fmt(star['rms_error_m'], 100)} | {_fmt(star['peak_error_m'], 100)} | "
        f"{_fmt(star['final_error_m'], 100)} | {star['min_rotor_rad_s']:.1f} / "
        f"{star['max_rotor_rad_s']:.1f} | {star['saturation_time_s']:.3f} |",
        "",
        "## The paper's claims on this simulation",
        "",
        "| claim | holds | measured |",
        "|---|---|---|",
    ]
    for c in metrics["claims"]:
        lines.append(f"| {c['text']} | {'yes' if c['holds'] else '**no**'} | {c['detail']} |")
    lines += ["", "## Figures", ""]
    captions = {
        "fig3_position.png": "Fig. 3: payload position",
        "fig4_attitude.png": "Fig. 4: attitude of the quadcopter",
        "fig5_swing.png": "Fig. 5: swing angles of the cable",
        "fig6_h2_performance.png": "Fig. 6: H2 performance ||z2(t)||",
        "fig7_singular_values.png": "Fig. 7: singular values of T_zinf,w(jw)",
        "star.png": "Star trajectory",
    }
    for name in files:
        lines += [f"![{captions.get(name, name)}]({name})", ""]
    t = metrics.get("timings_s", {})
    if t:
        lines += [
            "## Timings (this run)",
            "",
            ", ".join(f"{k} {v:.2f} s" for k, v in t.items()),
            "",
        ]
    return "\n".join(lines)


def write_outputs(
    exp: Experiment, out_dir: str | Path, progress: Progress | None = None
) -> dict[str, Any]:
    """Write the figures, report.md and metrics.json into out_dir; returns the metrics."""
    say = progress or _noop
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say(f"figures -> {out}")
    t0 = time.perf_counter()
    files = _figures(exp, out)
    exp.timings_s["figures"] = time.perf_counter() - t0
    metrics = metrics_dict(exp)
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    atomic_write_text(out / "report.md", render_report(metrics, files) + "\n")
    say(f"report -> {out / 'report.md'}")
    return metrics


def run_paper(
    out_dir: str | Path,
    airframe: Airframe | None = None,
    config: PaperConfig | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run the experiment and write its outputs; returns the metrics (as in metrics.json)."""
    exp = run_experiment(airframe, config, progress)
    return write_outputs(exp, out_dir, progress)
