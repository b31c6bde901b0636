"""The bridge flying on its estimate against the simulated vehicle (two processes, lockstep).

The oracle is the truth in the vehicle's own .tlog (``sim --log``): ``quadpayload log summary
DIR --truth VEHICLE.tlog`` scores the tracking from the true payload and the estimate against
the true state. Long flights: marked slow.
"""

from __future__ import annotations

import json
import math
import subprocess

import pytest

from quadpayload.bridge.flight.gains_cache import GainsCache
from tests.bridge_harness import cli, fly, free_udp_port, vehicle

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def gains_cache(tmp_path_factory, airframe):
    d = tmp_path_factory.mktemp("gains")
    GainsCache(d).get("mixed", airframe)
    return d


def _vehicle_has(flag: str) -> bool:
    out = subprocess.run(cli("sim", "--help"), capture_output=True, text=True, timeout=120)
    return flag in out.stdout


def _summary(log_dir, truth):
    res = subprocess.run(cli("log", "summary", str(log_dir), "--truth", str(truth), "--json"),
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _fly(tmp_path, cache, sim_extra, fly_extra):
    port = free_udp_port()
    truth = tmp_path / "vehicle.tlog"
    with vehicle([port], "--lockstep", "--log", str(truth), *sim_extra,
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        res = fly(port, tmp_path / "log", cache, "--design", "mixed", "--no-resynthesis",
                  "--max-age", "2", "--state-source", "estimate", *fly_extra)  # fmt: skip
    return res, tmp_path / "log", truth


def test_step_on_the_estimate_at_nominal_realism(tmp_path, gains_cache):
    if not _vehicle_has("--realism"):
        pytest.skip("the vehicle has no --realism yet (the sensing models, issue 14)")
    res, log_dir, truth = _fly(tmp_path, gains_cache, ["--realism", "nominal"],
                               ["--cable-sensor", "mavlink", "--motor-lag", "0.03"])  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "mission complete" in res.stderr
    s = _summary(log_dir, truth)
    assert s["state_source"] == "estimate"
    assert s["final_error_m"] <= 0.03  # the true payload
    est = s["estimation"]
    assert est["payload_position_rms_m"] <= 0.02
    assert est["cable_angle_rms_rad"] <= math.radians(0.5)
    assert est["cable_rate_rms_rad_s"] <= math.radians(3.0)
    # No garbage at nominal realism: only the gate's own false alarms, 1 - gate_probability
    # of the honest readings: about 0.6 expected in this flight's 6,400 (gate probability
    # 0.9999), 4 or more with a chance of 0.4 %
    assert est["outliers_dropped"] <= 3
    # log plot --truth: the estimate against the truth with its 3-sigma band, per group
    out = subprocess.run(cli("log", "plot", str(log_dir), "--truth", str(truth), "--out",
                             str(tmp_path / "fig")), capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr
    drawn = {p.rsplit("/", 1)[-1] for p in out.stdout.split()}
    assert {"estimate_payload_position.png", "estimate_cable_angles.png",
            "estimate_cable_rates.png"} <= drawn  # fmt: skip
    for name in drawn:
        assert (tmp_path / "fig" / name).stat().st_size > 10_000
    band = dict(item.rsplit(" ", 2)[:2] for item in
                out.stderr.split("band: ")[1].strip().split(", "))  # fmt: skip
    assert set(band) == {"xP", "yP", "zP", "alpha", "beta", "dalpha", "dbeta"}
    # a consistent filter's 3-sigma band holds the truth nearly always (the cable's truth is
    # exact; the payload's carries the autopilot's position bias, which the band covers)
    assert all(float(v) >= 90.0 for v in band.values()), band


def test_step_on_the_estimate_without_a_cable_sensor(tmp_path, gains_cache):
    """The swing from the quad's motion alone (the exact vehicle: what the estimator adds)."""
    sim_extra = ["--realism", "ideal"] if _vehicle_has("--realism") else []
    res, log_dir, truth = _fly(tmp_path, gains_cache, sim_extra, ["--cable-sensor", "none"])
    assert res.returncode == 0, res.stderr
    s = _summary(log_dir, truth)
    assert s["final_error_m"] <= 0.03
    assert s["estimation"]["cable_angle_rms_rad"] <= math.radians(3.0)


def test_harsh_realism_is_refused_safely_before_offboard(tmp_path, gains_cache):
    """Decimetre-grade sensing against the default (RTK-grade) noise: the estimator sees
    every position reading gated, never converges, and the bridge refuses the flight with
    the estimator's reason before it ever switches to OFFBOARD (never flown, never diverged).
    ``EstimatorConfig.for_grade("harsh")`` flies it (docs/estimation.md)."""
    if not _vehicle_has("--realism"):
        pytest.skip("the vehicle has no --realism")
    res, _, _ = _fly(tmp_path, gains_cache, ["--realism", "harsh"],
                     ["--cable-sensor", "mavlink", "--motor-lag", "0.05"])  # fmt: skip
    assert res.returncode != 0
    assert "estimator did not converge" in res.stderr
    assert "never in OFFBOARD" in res.stderr
    assert "mission complete" not in res.stderr


def test_harsh_realism_flies_with_the_harsh_sensing_grade(tmp_path, gains_cache):
    """``fly --sensing-grade harsh``: the estimator configured for plain GNSS, a 10-bit
    encoder and gusts engages at the harsh preset and follows the true payload through the
    whole step (the law itself is not made for those gusts: where the step ends is not
    judged here)."""
    if not _vehicle_has("--realism"):
        pytest.skip("the vehicle has no --realism")
    res, log_dir, truth = _fly(tmp_path, gains_cache, ["--realism", "harsh"],
                               ["--cable-sensor", "mavlink", "--motor-lag", "0.05",
                                "--sensing-grade", "harsh"])  # fmt: skip
    assert "engaged" in res.stderr, res.stderr
    s = _summary(log_dir, truth)
    assert s["end_reason"] in ("mission complete", "off target")  # flown to the end
    assert s["duration_s"] >= 10.0
    est = s["estimation"]
    assert est["payload_position_rms_m"] <= 0.10  # the true payload; 0.3 m position noise
    assert est["cable_angle_rms_rad"] <= math.radians(3.0)
    # and it knows its error: without the air's velocity in the filter the breeze's drag on
    # the quad went into the encoder's offsets, the cable angle ended 15 deg off (RMS) with
    # a claimed 1 deg, and no step's NEES was in the band
    assert est["nees_in_band_fraction"] >= 0.8
