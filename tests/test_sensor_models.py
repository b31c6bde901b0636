"""The vehicle's sensor, actuator and wind models against their own parameters.

Each model runs alone over a long series with a known truth; its statistics (sample standard
deviation, random-walk growth, autocorrelation, latency on the vehicle clock) are compared with
the parameters within tolerances set from the estimators' own sampling spread (about 4 sigma),
so a wrong factor (a variance for a deviation, a missing sqrt(dt), a doubled latency) fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadpayload.firmware_params import Airframe, ParamSet
from quadpayload.firmware_params.schema import SCHEMA
from quadpayload.sim.plant.kinematics import rotation as _rotation
from quadpayload.sim.plant.turbulence import DrydenTurbulence, drag_force_n, dryden_scales
from quadpayload.sim.vehicle.sensors.actuators import quantize_command, rotors_with_error
from quadpayload.sim.vehicle.sensors.cable_encoder import (
    CableEncoder,
    cable_direction_frd,
    direction_frd,
    joint_angles,
    quantize_angle,
)
from quadpayload.sim.vehicle.sensors.esc import RAD_S_TO_RPM, EscTelemetry
from quadpayload.sim.vehicle.sensors.estimate import EstimateModel, QuadTruth
from quadpayload.sim.vehicle.sensors.processes import (
    DelayLine,
    RateSampler,
    generators,
)
from quadpayload.sim.vehicle.sensors.realism import (
    HARSH,
    IDEAL,
    PARAM_NAMES,
    Realism,
    preset,
)

NOMINAL = Realism.from_params(ParamSet.defaults())
DT = 0.004


def _realism(**changes: float) -> Realism:
    """Everything ideal except ``changes`` (field names of :class:`Realism`)."""
    base = Realism.from_params(IDEAL)
    from dataclasses import replace

    return replace(base, **changes)


def _still(t: float) -> QuadTruth:
    return QuadTruth(t, (1.0, -2.0, -3.0), (0.1, 0.2, -0.3), (0.05, -0.02, 1.0),
                     (0.01, 0.02, 0.03), (0.0, 0.0, -9.81))  # fmt: skip


def _series(model: EstimateModel, n: int) -> list:
    out = []
    for k in range(n):
        t = k * DT
        if model.due(t):
            out.append(model.sample(_still(t)))
    return out


class TestPresets:
    def test_every_sim_parameter_is_in_the_schema_and_every_preset(self):
        assert set(IDEAL) == set(HARSH) == set(PARAM_NAMES)
        assert all(n in SCHEMA and len(n) <= 16 for n in PARAM_NAMES)
        for values in (IDEAL, HARSH):
            for n, v in values.items():
                assert SCHEMA[n].minimum <= v <= SCHEMA[n].maximum, n

    def test_nominal_is_the_schema_default_and_ideal_turns_everything_off(self):
        defaults = ParamSet.defaults()
        assert Realism.from_params(preset("nominal", defaults)) == NOMINAL
        assert Realism.from_params(preset("ideal", defaults)).is_ideal
        assert not NOMINAL.is_ideal
        with pytest.raises(ValueError, match="unknown realism"):
            preset("mild", defaults)

    def test_nominal_meets_the_issue(self):
        # ~1 cm position, a few tenths of a degree attitude, 5-20 ms latency, 30 ms rotors.
        assert 0.005 <= NOMINAL.pos_noise_m <= 0.02
        assert math.radians(0.1) <= NOMINAL.att_noise_rad <= math.radians(0.5)
        assert 0.005 <= NOMINAL.est_latency_s <= 0.020
        assert NOMINAL.motor_tau_s == pytest.approx(0.030)
        assert NOMINAL.cable_bits == 12 and NOMINAL.cable_rate_hz == 200

    def test_bad_values_are_refused_naming_the_parameter(self):
        with pytest.raises(ValueError, match="SIM_POS_NOISE"):
            _realism(pos_noise_m=-1.0)
        with pytest.raises(ValueError, match="SIM_EST_LAT"):
            _realism(est_latency_s=math.nan)


class TestProcesses:
    def test_rate_sampler_keeps_the_long_run_rate_on_a_coarser_tick(self):
        s = RateSampler(200.0)
        hits = [k * DT for k in range(2500) if s.due(k * DT)]  # 10 s on a 4 ms tick
        assert len(hits) == pytest.approx(2000, abs=2)
        assert min(np.diff(hits)) >= DT - 1e-12

    def test_delay_line_shows_a_sample_exactly_latency_later(self):
        d: DelayLine[float] = DelayLine(0.010)
        seen = {}
        for k in range(100):
            t = k * 0.001
            d.push(t, t)
            v = d.visible(t)
            if v is not None:
                seen.setdefault(v, t)
        assert all(abs(sent - sample - 0.010) < 1e-9 for sample, sent in seen.items())

    def test_generators_are_independent_streams_of_one_seed(self):
        a, b = generators(7), generators(7)
        assert a["estimate"].standard_normal() == b["estimate"].standard_normal()
        assert generators(7)["cable"].standard_normal() != generators(8)["cable"].standard_normal()
        assert generators(7)["cable"].standard_normal() != generators(7)["esc"].standard_normal()


class TestEstimate:
    def test_white_noise_of_position_velocity_attitude_rates_and_imu(self):
        r = _realism(pos_noise_m=0.01, vel_noise_m_s=0.03, att_noise_rad=0.004,
                     gyro_noise_rad_s=0.002, accel_noise_m_s2=0.02)  # fmt: skip
        g = generators(1)
        samples = _series(EstimateModel(r, g["estimate"], g["imu"]), 8_000)
        truth = _still(0.0)
        pos = np.array([s.quad_position_ned for s in samples]) - truth.position_ned_m
        vel = np.array([s.quad_velocity_ned for s in samples]) - truth.velocity_ned_m_s
        att = np.array([s.euler for s in samples]) - truth.euler_rad
        rates = np.array([s.rates_frd for s in samples]) - truth.rates_frd_rad_s
        acc = np.array([s.imu_accel_frd for s in samples]) - truth.specific_force_frd_m_s2
        # 8000 samples per axis: relative spread of a sample std 0.8 %; 3 % is ~4 sigma.
        for err, std in ((pos, 0.01), (vel, 0.03), (att, 0.004), (rates, 0.002), (acc, 0.02)):
            assert np.std(err, axis=0) == pytest.approx([std] * 3, rel=0.03)
            assert np.abs(np.mean(err, axis=0)).max() < 4 * std / math.sqrt(len(err))
        assert samples[0].position_var_m2 == pytest.approx(0.01**2)

    def test_position_bias_wanders_as_its_random_walk(self):
        n_rw, lag = 0.005, 25  # increments over 0.1 s at 250 Hz
        g = generators(2)
        m = EstimateModel(
            _realism(pos_rw_m_sqrt_s=n_rw, est_rate_hz=250.0), g["estimate"], g["imu"]
        )
        pos = np.array([s.quad_position_ned for s in _series(m, 15_000)])  # 60 s
        inc = pos[lag::lag] - pos[:-lag:lag]
        # 600 increments x 3 axes: relative spread of the variance ~3.3 %.
        assert np.var(inc) == pytest.approx(n_rw**2 * lag * DT, rel=0.15)

    def test_gyro_bias_is_in_the_imu_not_in_the_estimated_rates(self):
        g = generators(3)
        m = EstimateModel(_realism(gyro_rw_rad_s_sqrt_s=0.01), g["estimate"], g["imu"])
        s = _series(m, 5000)[-1]
        assert s.rates_frd == pytest.approx(_still(0).rates_frd_rad_s, abs=1e-15)
        assert np.abs(np.subtract(s.imu_gyro_frd, s.rates_frd)).max() > 1e-3

    def test_latency_and_sample_time_on_the_vehicle_clock(self):
        g = generators(0)
        m = EstimateModel(_realism(est_latency_s=0.012, est_rate_hz=250.0), g["estimate"], g["imu"])
        first_seen = {}
        for k in range(500):
            t = k * 0.001
            if m.due(t):
                m.sample(_still(t))
            v = m.visible(t)
            if v is not None:
                first_seen.setdefault(v.time_s, t)
        lat = [sent - sample for sample, sent in first_seen.items()]
        assert len(lat) > 100
        assert max(abs(x - 0.012) for x in lat) < 1e-9
        assert np.diff(sorted(first_seen)) == pytest.approx(0.004)


class TestCableEncoder:
    def test_joint_angles_invert_the_gimbal_geometry(self):
        rng = np.random.default_rng(0)
        for ax, ay in rng.uniform(-1.2, 1.2, (200, 2)):
            assert joint_angles(direction_frd(ax, ay)) == pytest.approx((ax, ay), abs=1e-12)
        assert joint_angles(np.array([0.0, 0.0, 1.0])) == (0.0, 0.0)

    def test_hanging_straight_below_a_level_quad_reads_zero(self):
        d = cable_direction_frd(math.pi / 2, 0.0, _rotation(0.0, 0.0, 0.3))
        assert d == pytest.approx([0.0, 0.0, 1.0], abs=1e-15)
        # Rolled right by 0.1 rad, the quad sees the payload hang towards its right (+y):
        # d = (0, sin 0.1, cos 0.1), so angle_x = -0.1.
        d = cable_direction_frd(math.pi / 2, 0.0, _rotation(0.1, 0.0, 0.0))
        assert d == pytest.approx([0.0, math.sin(0.1), math.cos(0.1)])
        assert joint_angles(d) == pytest.approx((-0.1, 0.0))

    def test_quantization_is_within_half_a_count_and_counts_give_the_angle(self):
        cpr = 4096
        for a in np.linspace(-3.0, 3.0, 1001):
            c = quantize_angle(a, cpr)
            assert abs(c * 2 * math.pi / cpr - a) <= math.pi / cpr + 1e-12
        assert quantize_angle(math.pi, cpr) == -cpr // 2

    def test_noise_and_mounting_offset_show_as_spread_and_bias(self):
        r = _realism(cable_bits=16, cable_noise_rad=0.002, cable_offset_x_rad=0.01,
                     cable_offset_y_rad=-0.02)  # fmt: skip
        enc = CableEncoder(r, np.random.default_rng(2))
        d = direction_frd(0.1, -0.05)
        reads = np.array([(x.angle_x_rad, x.angle_y_rad)
                          for x in (enc.sample(k * DT, d) for k in range(10_000))])  # fmt: skip
        err = reads - (0.1, -0.05)
        assert np.mean(err, axis=0) == pytest.approx([0.01, -0.02], abs=1e-4)
        assert np.std(err, axis=0) == pytest.approx([0.002, 0.002], rel=0.05)

    def test_readings_are_released_once_after_the_latency(self):
        enc = CableEncoder(
            _realism(cable_rate_hz=200.0, cable_latency_s=0.005), np.random.default_rng(0)
        )
        out = []
        for k in range(1000):
            t = k * 0.001
            if enc.due(t):
                enc.sample(t, np.array([0.0, 0.0, 1.0]))
            out += [(r.time_s, t) for r in enc.ready(t)]
        assert len(out) == pytest.approx(200, abs=2)
        assert all(abs(sent - sample - 0.005) < 1e-9 for sample, sent in out)


class TestEsc:
    def test_rpm_noise_and_units(self):
        esc = EscTelemetry(_realism(esc_noise_rpm=25.0), np.random.default_rng(4))
        omega = np.array([500.0, 510.0, 520.0, 530.0])
        rpm = np.array([esc.sample(k * DT, omega).rpm for k in range(10_000)])
        assert np.mean(rpm, axis=0) == pytest.approx(omega * RAD_S_TO_RPM, abs=1.5)
        # Rounding to whole rpm adds 1/12 rpm^2 of variance.
        assert np.std(rpm, axis=0) == pytest.approx([math.sqrt(25.0**2 + 1 / 12)] * 4, rel=0.05)


class TestActuators:
    def test_quantization_to_the_esc_steps(self):
        om = np.array([0.0, 123.4, 500.04, 1000.0])
        q = quantize_command(om, 1000.0, 2000)
        assert np.abs(q - om).max() <= 0.25 + 1e-12
        assert q * 2000 / 1000.0 == pytest.approx(np.round(q * 2000 / 1000.0))
        assert quantize_command(om, 1000.0, 0) is om

    def test_coefficient_error_scales_thrust_and_moment(self):
        p = ParamSet.defaults()
        e = rotors_with_error(p, 0.05, -0.1)
        a, b = Airframe.from_params(p), Airframe.from_params(e)
        # The airframe's thrust per rotor speed squared follows the coefficient.
        assert b.kf == pytest.approx(1.05 * a.kf, rel=1e-6)
        for i in range(4):
            assert e[f"CA_ROTOR{i}_CT"] == pytest.approx(1.05 * p[f"CA_ROTOR{i}_CT"], rel=1e-6)
            assert e[f"CA_ROTOR{i}_KM"] == pytest.approx(0.9 * p[f"CA_ROTOR{i}_KM"], rel=1e-6)


class TestWind:
    def test_scale_lengths_and_intensities_follow_mil_f_8785c(self):
        # At 100 ft: L_w = 100 ft; L_u = 100 / (0.177 + 0.0823)^1.2 ft; sigma_u = sigma_w / k^0.4.
        sc = dryden_scales(100 * 0.3048, 7.7)
        k = 0.177 + 0.000823 * 100
        assert sc.length_w_m == pytest.approx(30.48)
        assert sc.length_u_m == pytest.approx(100 / k**1.2 * 0.3048)
        assert sc.sigma_w_m_s == pytest.approx(0.77)
        assert sc.sigma_u_m_s == pytest.approx(0.77 / k**0.4)
        assert dryden_scales(0.0, 7.7) == dryden_scales(10 * 0.3048, 7.7)  # clamped at 10 ft

    def test_gust_intensity_and_correlation_match_the_spectra(self):
        v = 100.0  # short time constants: ~1600 correlation times of u in the series
        turb = DrydenTurbulence(7.7, v, np.random.default_rng(5), altitude_m=5.0)
        sc = turb.scales
        g = np.array([turb.step(DT) for _ in range(150_000)])  # 600 s
        assert np.std(g, axis=0) == pytest.approx(
            [sc.sigma_u_m_s, sc.sigma_v_m_s, sc.sigma_w_m_s], rel=0.08
        )
        for i, (length, expected) in enumerate(
            (
                (sc.length_u_m, math.exp(-1)),
                (sc.length_v_m, 0.5 * math.exp(-1)),
                (sc.length_w_m, 0.5 * math.exp(-1)),
            )  # fmt: skip
        ):
            lag = int(round(length / v / DT))
            x = g[:, i]
            r = np.mean(x[:-lag] * x[lag:]) / np.var(x)
            assert r == pytest.approx(expected, abs=0.06), i

    def test_the_statistics_do_not_depend_on_the_step(self):
        turb = DrydenTurbulence(7.7, 100.0, np.random.default_rng(6), altitude_m=5.0)
        g = np.array([turb.step(0.001 if k % 2 else 0.004) for k in range(60_000)])
        assert np.std(g[:, 2]) == pytest.approx(turb.scales.sigma_w_m_s, rel=0.08)

    def test_drag_is_quadratic_along_the_relative_air(self):
        f = drag_force_n(0.01, np.array([3.0, -4.0, 0.0]))
        assert f == pytest.approx(0.5 * 1.225 * 0.01 * 5.0 * np.array([3.0, -4.0, 0.0]))
        assert np.all(DrydenTurbulence(0.0, 5.0, np.random.default_rng(0)).step(DT) == 0.0)
