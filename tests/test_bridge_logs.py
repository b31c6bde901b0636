"""Internals CSV, event log, metrics and the ``quadpayload log`` command."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from quadpayload.bridge.analysis import log_tools
from quadpayload.bridge.flight.internals_log import (
    COLUMNS,
    EVENTS_FILE,
    INTERNALS_FILE,
    EventLog,
    InternalsLog,
    InternalsLogError,
    read_events,
    read_internals,
)
from quadpayload.sim.plant.state import ALPHA, PAYLOAD_POSITION, XP, ZP


def _second_order_step(zeta=0.5, wn=4.0, d=(-1.0, 1.0, 1.0), rate=250.0, t_end=6.0):
    """Payload moving from 0 to d as an underdamped 2nd-order step; reference at d from t=0."""
    t = np.arange(0.0, t_end, 1.0 / rate)
    wd = wn * math.sqrt(1 - zeta**2)
    s = 1 - np.exp(-zeta * wn * t) * (
        np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)
    )
    x = np.zeros((len(t), 16))
    x[:, ALPHA] = math.pi / 2
    for k, i in enumerate((0, 2, 4)):
        x[:, i] = d[k] * s
    x_d = np.zeros_like(x)
    x_d[:, ALPHA] = math.pi / 2
    x_d[:, PAYLOAD_POSITION] = d
    return t, x, x_d


def _write_log(directory, t, x, x_d, latency=None, gains=None, events=()):
    omega = 700.0 + 10 * np.sin(t)[:, None] * np.ones(4)
    with InternalsLog(directory / INTERNALS_FILE) as log:
        for k in range(len(t)):
            ebar = np.r_[x_d[k] - x[k], 0.0, 0.0, 0.0]
            log.write(
                t[k],
                x[k],
                x_d[k],
                ebar,
                omega[k],
                math.nan if latency is None else latency[k],
                0 if gains is None else gains[k],
                du_rad_s=np.zeros(4),
                saturated=np.array([False, k % 2 == 1, False, False]),
            )
    with EventLog(directory / EVENTS_FILE) as ev:
        for e in events:
            ev.write(**e)
    return omega


class TestInternalsLog:
    def test_round_trip(self, tmp_path):
        t, x, x_d = _second_order_step(t_end=0.2)
        omega = _write_log(tmp_path, t, x, x_d, latency=np.full(len(t), 1e-4))
        d = read_internals(tmp_path / INTERNALS_FILE)
        np.testing.assert_array_equal(d["t_s"], t)
        np.testing.assert_array_equal(d["x"], x)
        np.testing.assert_array_equal(d["omega"], omega)
        np.testing.assert_array_equal(d["ebar"][:, :16], x_d - x)
        np.testing.assert_array_equal(d["saturated"][:, 1], np.arange(len(t)) % 2 == 1)
        assert not d["saturated"][:, [0, 2, 3]].any()
        assert (tmp_path / INTERNALS_FILE).read_text().splitlines()[0].split(",") == list(COLUMNS)

    def test_rows_reach_the_file_within_the_flush_interval(self, tmp_path):
        now = [0.0]
        log = InternalsLog(tmp_path / "i.csv", flush_interval_s=0.1, clock=lambda: now[0])
        z16, z19 = np.zeros(16), np.zeros(19)
        log.write(0.0, z16, z16, z19, np.zeros(4))
        now[0] = 0.1
        log.write(0.1, z16, z16, z19, np.zeros(4))
        lines = (tmp_path / "i.csv").read_text().splitlines()  # read while still open
        log.close()
        assert len(lines) == 3

    def test_wrong_shapes_are_refused(self, tmp_path):
        with InternalsLog(tmp_path / "i.csv") as log, pytest.raises(InternalsLogError):
            log.write(0.0, np.zeros(16), np.zeros(16), np.zeros(16), np.zeros(4))

    def test_row_cut_short_by_a_crash_is_dropped(self, tmp_path):
        t, x, x_d = _second_order_step(t_end=0.1)
        _write_log(tmp_path, t, x, x_d)
        path = tmp_path / INTERNALS_FILE
        path.write_text(path.read_text()[:-40])
        assert len(read_internals(path)["t_s"]) == len(t) - 1

    def test_not_a_log_is_a_clear_error(self, tmp_path):
        (tmp_path / "i.csv").write_text("a,b\n1,2\n")
        with pytest.raises(InternalsLogError, match="not an internals log"):
            read_internals(tmp_path / "i.csv")

    def test_events_round_trip(self, tmp_path):
        with EventLog(tmp_path / EVENTS_FILE) as ev:
            ev.write(1.5, "gains_swapped", airframe_hash="ab", K=np.eye(2))
        (e,) = read_events(tmp_path / EVENTS_FILE)
        assert e == {
            "t_s": 1.5,
            "event": "gains_swapped",
            "airframe_hash": "ab",
            "K": [[1.0, 0.0], [0.0, 1.0]],
        }


def _data(t, x, x_d, omega=None, sat=None):
    n = len(t)
    return {
        "t_s": t,
        "x": x,
        "x_d": x_d,
        "omega": np.full((n, 4), 700.0) if omega is None else omega,
        "du": np.zeros((n, 4)),
        "saturated": np.zeros((n, 4), bool) if sat is None else sat,
    }


class TestMetrics:
    """The log is scored with the paper report's metrics (quadpayload.bridge.analysis.metrics)."""

    def test_second_order_step_matches_its_closed_form(self):
        zeta, wn = 0.5, 4.0
        t, x, x_d = _second_order_step(zeta, wn, rate=2000.0, t_end=8.0)
        m = log_tools.flight_metrics(_data(t, x, x_d), "step")
        expected_overshoot = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
        assert m["overshoot"] == pytest.approx(expected_overshoot, rel=1e-3)
        assert m["final_error_m"] < 1e-4
        # the envelope bounds the settling time into 5 % of the step
        bound = math.log(1 / math.sqrt(1 - zeta**2) / 0.05) / (zeta * wn)
        assert 0.5 * bound < m["settling_time_s"] <= bound

    def test_first_order_rise_time_is_tau_ln9(self):
        tau = 0.4
        t = np.arange(0, 5, 1e-3)
        x = np.zeros((len(t), 16))
        x[:, ZP] = 1 - np.exp(-t / tau)
        x_d = np.zeros_like(x)
        x_d[:, ZP] = 1.0
        m = log_tools.flight_metrics(_data(t, x, x_d), "step")
        assert m["rise_time_s"] == pytest.approx(tau * math.log(9), abs=2e-3)
        assert m["overshoot"] == 0.0

    def test_saturation_time_comes_from_the_logged_flags(self, tmp_path):
        t, x, x_d = _second_order_step(t_end=1.0)
        sat = np.zeros((len(t), 4), bool)
        sat[10:35, 2] = True  # 25 steps at 250 Hz
        with InternalsLog(tmp_path / INTERNALS_FILE) as log:
            for k in range(len(t)):
                log.write(
                    t[k],
                    x[k],
                    x_d[k],
                    np.zeros(19),
                    np.full(4, 700.0),
                    saturated=sat[k],
                    du_rad_s=np.zeros(4),
                )
        s = log_tools.summarize(tmp_path)
        assert s["saturation_time_s"] == pytest.approx(0.1)
        assert s["mission"] == "step"

    def test_a_moving_reference_is_scored_as_tracking(self):
        t = np.linspace(0, 2, 101)
        x = np.zeros((101, 16))
        x_d = np.zeros_like(x)
        x_d[:, XP] = t
        x[:, XP] = t - 0.1
        m = log_tools.flight_metrics(_data(t, x, x_d), "star")
        assert m["rms_error_m"] == pytest.approx(0.1) and m["peak_error_m"] == pytest.approx(0.1)

    def test_never_settling_is_nan_not_a_number_of_seconds(self):
        t, x, x_d = _second_order_step(t_end=0.3)
        m = log_tools.flight_metrics(_data(t, x, x_d), "step")
        assert math.isnan(m["settling_time_s"])

    def test_latency_percentiles(self):
        lat = np.r_[np.full(990, 1e-4), np.full(10, 4e-3), [math.nan]]
        m = log_tools.latency_metrics(lat)
        assert m["latency_median_ms"] == pytest.approx(0.1)
        assert m["latency_max_ms"] == pytest.approx(4.0)
        assert 0.1 < m["latency_p99_ms"] <= 4.0


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "quadpayload.bridge.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("flight")
    t, x, x_d = _second_order_step()
    gains = (t > 3.0).astype(int)
    _write_log(
        d,
        t,
        x,
        x_d,
        latency=np.full(len(t), 2e-4),
        gains=gains,
        events=[
            dict(t_s=3.0, event="gains_swapped"),
            dict(t_s=6.0, event="end", reason="mission complete"),
        ],
    )
    return d


class TestLogCommand:
    def test_summary_json_has_the_metrics(self, log_dir):
        result = _cli("log", "summary", str(log_dir), "--json")
        assert result.returncode == 0, result.stderr
        s = json.loads(result.stdout)
        assert s["steps"] == 1500 and s["gain_swaps"] == 1
        assert s["end_reason"] == "mission complete"
        assert s["latency_median_ms"] == pytest.approx(0.2)
        assert s["overshoot"] == pytest.approx(0.163, abs=1e-3)
        from quadpayload.bridge.analysis.metrics import StepMetrics

        assert set(StepMetrics.__dataclass_fields__) <= set(s)
        assert s == json.loads(json.dumps(log_tools.summarize(log_dir)))

    def test_summary_table(self, log_dir):
        result = _cli("log", "summary", str(log_dir))
        assert result.returncode == 0
        assert any(line.split()[0] == "settling_time_s" for line in result.stdout.splitlines())

    def test_plot_writes_the_figures(self, log_dir, tmp_path):
        result = _cli("log", "plot", str(log_dir), "--out", str(tmp_path))
        assert result.returncode == 0, result.stderr
        names = sorted(p.name for p in tmp_path.iterdir())
        assert names == [
            "attitude.png",
            "cable_angles.png",
            "latency.png",
            "payload_position.png",
            "rotor_speeds.png",
        ]
        assert all((tmp_path / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names)

    def test_missing_directory_is_one_line_and_exit_2(self, tmp_path):
        result = _cli("log", "summary", str(tmp_path / "nope"))
        assert result.returncode == 2
        assert result.stderr.count("\n") == 1 and "cannot read" in result.stderr


def test_non_utf8_logs_are_refused_with_the_log_error(tmp_path):
    p = tmp_path / "internals.csv"
    p.write_bytes(b"\xff\xfe t_s")
    with pytest.raises(InternalsLogError, match="not UTF-8"):
        read_internals(p)
    with pytest.raises(InternalsLogError, match="not UTF-8"):
        read_events(p)
