"""The bridge flies the robust mixed design (the default flight design) over MAVLink."""

from __future__ import annotations

import numpy as np
import pytest

from quadpayload.bridge.control.flight_designs import DEFAULT_FLIGHT_DESIGN, shipped_gains
from quadpayload.bridge.flight.gains_cache import GainsCache
from quadpayload.bridge.flight.internals_log import read_internals
from quadpayload.sim.plant.state import PAYLOAD_POSITION
from tests.bridge_harness import fly, free_udp_port, vehicle

STEP = np.array([-1.0, 1.0, 1.0])


def test_robust_mixed_is_the_default_and_its_certified_gains_ship(tmp_path, airframe):
    assert DEFAULT_FLIGHT_DESIGN == "robust-mixed"
    gains, cached = GainsCache(tmp_path).get("robust-mixed", airframe)
    assert not cached and gains.K.shape == (4, 27)
    assert gains.margins["delay_s"] >= 0.04  # the certified, shipped file
    again, cached = GainsCache(tmp_path).get("robust-mixed", airframe)
    assert cached and np.array_equal(again.K, gains.K)
    assert shipped_gains("robust-mixed", airframe) is not None


@pytest.mark.slow
def test_lockstep_step_with_the_robust_design_matches_the_in_process_simulation(
    tmp_path, plant, airframe
):
    from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
    from quadpayload.bridge.control.flight_designs import make_flight_law
    from quadpayload.bridge.control.law import LawConfig
    from quadpayload.bridge.control.reference import StepReference

    cache = tmp_path / "gains"
    gains, _ = GainsCache(cache).get("robust-mixed", airframe)
    port = free_udp_port()
    log_dir = tmp_path / "log"
    # ideal realism: exact, immediate telemetry and rotors, and the bridge on the truth, so
    # the in-process simulation of the same law is the oracle
    with vehicle([port], "--lockstep", "--realism", "ideal", "--truth",
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, log_dir, cache, "--no-resynthesis", "--max-age", "2",
                  "--state-source", "truth")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "robust-mixed" in res.stderr and "mission complete" in res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, list(PAYLOAD_POSITION)]
    start = pos[0]
    assert np.linalg.norm(pos[-1] - (start + STEP)) < 0.02
    ref = StepReference(plant, target_m=tuple(start + STEP), start_m=tuple(start),
                        t_step_s=0.5, duration_s=float(d["t_s"][-1]))  # fmt: skip
    law = make_flight_law(gains, LawConfig(omega_max_rad_s=airframe.omega_max_rad_s), airframe)
    sim = simulate(plant, law, ref, SimConfig(duration_s=float(d["t_s"][-1])), x0=d["x"][0])
    gap = np.linalg.norm(pos - sim.position_m, axis=1)
    assert gap.max() < 0.01, f"largest gap {gap.max():.4f} m"
    # the prefilter: no overshoot to speak of along the step
    progress = (pos - start) @ STEP / (STEP @ STEP)
    assert progress.max() < 1.05


@pytest.mark.slow
def test_robust_design_flies_the_step_at_nominal_realism(tmp_path, airframe):
    # the vehicle's nominal realism (rotor lag, wind) with the bridge on the truth: the
    # design's margins alone (on the estimate: the demo and test_estimation_flight.py)
    cache = tmp_path / "gains"
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], "--lockstep", "--realism", "nominal", "--truth",
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, log_dir, cache, "--no-resynthesis", "--max-age", "2",
                  "--state-source", "truth")  # fmt: skip
    assert res.returncode == 0, res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, list(PAYLOAD_POSITION)]
    assert np.linalg.norm(pos[-1] - (pos[0] + STEP)) < 0.03


def _shipped_payload_kg() -> float:
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe

    return Airframe.from_file(DEFAULT_PARAMS_PATH).payload_mass_kg


def _true_params(tmp_path, mass_scale: float, cable_scale: float):
    """The shipped .params file with another payload mass and cable length (the airframe that
    flies, while the bridge and the parameter server keep the shipped one)."""
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH

    out = []
    for line in DEFAULT_PARAMS_PATH.read_text().splitlines():
        cols = line.split("\t")
        if len(cols) >= 4 and cols[2] in ("QP_MASS_PAY", "QP_CABLE_LEN"):
            scale = mass_scale if cols[2] == "QP_MASS_PAY" else cable_scale
            cols[3] = repr(float(cols[3]) * scale)
            line = "\t".join(cols)
        out.append(line)
    path = tmp_path / f"true-{mass_scale}-{cable_scale}.params"
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.mark.slow
@pytest.mark.parametrize(
    "mass_scale, cable_scale", [(0.5, 0.7), (0.5, 1.3), (1.5, 0.7), (1.5, 1.3)]
)
def test_robust_design_flies_the_step_at_the_box_corners(tmp_path, mass_scale, cable_scale):
    # nominal realism, the payload and cable of a corner of the box in the physics only, the
    # bridge on the truth (on the estimate: the test below)
    true = _true_params(tmp_path, mass_scale, cable_scale)
    port = free_udp_port()
    log_dir = tmp_path / "log"
    with vehicle([port], "--lockstep", "--realism", "nominal", "--true-params", str(true),
                 "--truth", log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, log_dir, tmp_path / "gains", "--no-resynthesis", "--max-age", "2",
                  "--state-source", "truth")  # fmt: skip
    assert res.returncode == 0, res.stderr
    d = read_internals(log_dir / "internals.csv")
    pos = d["x"][:, list(PAYLOAD_POSITION)]
    final = np.linalg.norm(pos[-1] - (pos[0] + STEP))
    peak = float(((pos - pos[0]) @ STEP / (STEP @ STEP)).max())
    print(f"corner {mass_scale}x payload {cable_scale}x cable: final {final * 100:.2f} cm, "
          f"peak progress {peak:.3f}")  # fmt: skip
    assert final < 0.03


#: The paper's step as this project simulates it (``quadpayload paper``, the campaign's
#: ``step``): 20 s after the set-point jump, after the flight's 0.5 s of hover. The flight's
#: default step (10.5 s in all) ends 10 s after the jump, while the robust design's slowest
#: mode (-0.34 +- 0.66j 1/s, on its decay bound) still rings: at 10.5 s the corners on the
#: estimate end 2.6-3.8 cm off (docs/synthesis.md), at 20.5 s 1.2-1.7 cm.
PAPER_STEP = {"kind": "step", "step_at_s": 0.5, "duration_s": 20.5}


@pytest.mark.slow
@pytest.mark.parametrize(
    "mass_scale, cable_scale", [(0.5, 1.0), (1.5, 1.0), (0.5, 0.7), (0.5, 1.3), (1.5, 0.7),
                                (1.5, 1.3)],
)  # fmt: skip
def test_robust_design_on_the_estimate_at_the_box_corners(tmp_path, mass_scale, cable_scale):
    # The goal: nominal realism, the bridge on its estimator, a corner of the box in
    # the physics only; the oracle is the truth in the vehicle's own .tlog.
    import json
    import subprocess

    from quadpayload.bridge.analysis.estimation_score import read_truth
    from quadpayload.bridge.flight.estimator_log import read_estimator_log
    from tests.bridge_harness import cli

    true = _true_params(tmp_path, mass_scale, cable_scale)
    mission = tmp_path / "paper-step.json"
    mission.write_text(json.dumps(PAPER_STEP))
    port = free_udp_port()
    truth = tmp_path / "vehicle.tlog"
    log_dir = tmp_path / "log"
    with vehicle([port], "--lockstep", "--realism", "nominal", "--true-params", str(true),
                 "--log", str(truth), log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, log_dir, tmp_path / "gains", "--no-resynthesis", "--max-age", "2",
                  "--state-source", "estimate", "--cable-sensor", "mavlink",
                  "--motor-lag", "0.03", "--mission", str(mission),
                  timeout_s=300)  # fmt: skip
    assert res.returncode == 0, res.stderr
    # The estimator's part: the payload where it truly hangs at the end (the airframe file's
    # cable length would put it 15 cm off at the 0.7x and 1.3x corners).
    est = read_estimator_log(log_dir / "estimator.csv")
    x_true = read_truth(truth).at(est["t_vehicle_s"][-1:])[0]
    pos = list(PAYLOAD_POSITION)
    est_error = float(np.linalg.norm(est["xhat"][-1, pos] - x_true[pos]))
    out = subprocess.run(cli("log", "summary", str(log_dir), "--truth", str(truth), "--json"),
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["state_source"] == "estimate"
    # The trim: the hover and feed-forward for the payload the estimator learned before
    # OFFBOARD, not the airframe file's.
    events = [json.loads(line) for line in (log_dir / "events.jsonl").read_text().splitlines()]
    trim = next(e for e in events if e["event"] == "trim")
    assert abs(trim["payload_mass_kg"] - mass_scale * _shipped_payload_kg()) < 0.002
    print(f"corner {mass_scale}x payload {cable_scale}x cable, on the estimate: true final "
          f"error {s['final_error_m'] * 100:.2f} cm, estimate {est_error * 100:.2f} cm off "
          f"the true payload")  # fmt: skip
    assert est_error <= 0.02
    assert s["final_error_m"] <= 0.03
