"""The sensor models' fast paths give what one numpy draw per sample gives, bitwise.

The ESC, the cable encoder and the estimate draw their noise in blocks (``NoiseRows``) and do
their arithmetic in Python floats, so a seed's run is what a straightforward one-draw-per-sample
model gives; each reference here is that straightforward model, on its own generator of the
same seed. The vehicle reuses its quantized rotor command while the command holds: a new
command must give its own quantization at once.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from quadpayload.firmware_params import ParamSet
from quadpayload.sim.plant.kinematics import wrap_pi
from quadpayload.sim.plant.sensing.actuators import quantize_command
from quadpayload.sim.plant.sensing.cable_encoder import (
    CableEncoder,
    joint_angles,
    quantize_angle,
)
from quadpayload.sim.plant.sensing.esc import RAD_S_TO_RPM, EscTelemetry
from quadpayload.sim.plant.sensing.estimate import EstimateModel, QuadTruth
from quadpayload.sim.plant.sensing.processes import NoiseRows, generators
from quadpayload.sim.plant.sensing.realism import Realism
from quadpayload.sim.vehicle.sensing import Sensing
from quadpayload.sim.vehicle.sensors.suite import sensor_truth
from quadpayload.sim.vehicle.telemetry import Snapshot

NOMINAL = Realism.from_params(ParamSet.defaults())
N = 700  # more than two blocks of 256 rows


def test_noise_rows_are_the_per_sample_draws():
    rows = NoiseRows(np.random.default_rng(5), 3, block=7)
    ref = np.random.default_rng(5)
    for _ in range(30):
        assert rows.next() == ref.standard_normal(3).tolist()


def test_esc_readings_are_one_draw_per_sample():
    r = replace(NOMINAL, esc_noise_rpm=40.0)
    esc = EscTelemetry(r, generators(11)["esc"])
    ref = generators(11)["esc"]
    for k in range(N):
        w = np.array([600.0, 650.0, 700.0 + k, 0.5])  # the last one rounds up from below 0
        got = esc.sample(k * 0.01, w)
        rpm = w * RAD_S_TO_RPM + r.esc_noise_rpm * ref.standard_normal(4)
        assert got.rpm == tuple(int(round(max(0.0, v))) for v in rpm)


def test_cable_readings_are_one_draw_per_sample():
    r = replace(NOMINAL, cable_noise_rad=0.01, cable_offset_x_rad=0.003)
    enc = CableEncoder(r, generators(12)["cable"])
    ref = generators(12)["cable"]
    cpr = 1 << r.cable_bits
    for k in range(N):
        d = (0.1 * math.sin(k * 0.01), 0.05, 0.99)
        got = enc.sample(k * 0.005, d)
        ax, ay = joint_angles(d)
        nx, ny = ref.standard_normal(2)
        ax = ax + r.cable_offset_x_rad + r.cable_noise_rad * nx
        ay = ay + r.cable_offset_y_rad + r.cable_noise_rad * ny
        assert (got.count_x, got.count_y) == (quantize_angle(ax, cpr), quantize_angle(ay, cpr))


def test_estimate_samples_are_one_draw_per_sample():
    g = generators(13)
    model = EstimateModel(NOMINAL, g["estimate"], g["imu"])
    ref_g = generators(13)
    r = NOMINAL
    bias = np.zeros(12)
    last = None
    for k in range(N):
        t = k * 0.004
        p, v, e = (1.0 + 0.001 * k, -2.0, -3.0), (0.1, 0.2, -0.3), (0.05, -0.02, 3.14)
        w, f = (0.01, 0.02, 0.03), (0.1, 0.2, -9.8)
        got = (
            model.sample(QuadTruth(t, p, v, e, w, f))
            if k % 2
            else model.sample_of(t, p, v, e, w, f)
        )
        n, m = ref_g["estimate"].standard_normal(15), ref_g["imu"].standard_normal(12)
        sq = math.sqrt(0.0 if last is None else t - last)
        last = t
        rw = np.repeat([r.pos_rw_m_sqrt_s, r.att_rw_rad_sqrt_s, r.gyro_rw_rad_s_sqrt_s,
                        r.accel_rw_m_s2_sqrt_s], 3)  # fmt: skip
        bias += rw * sq * np.concatenate((n[9:15], m[6:12]))
        rates = np.add(w, r.gyro_noise_rad_s * m[0:3])
        pos = np.add(p, bias[0:3]) + r.pos_noise_m * n[0:3]
        att = np.add(e, bias[3:6]) + r.att_noise_rad * n[6:9]
        assert got.quad_position_ned == tuple(pos.tolist())
        assert got.quad_velocity_ned == tuple((np.add(v, r.vel_noise_m_s * n[3:6])).tolist())
        assert got.euler == (att[0], att[1], wrap_pi(att[2]))
        assert got.rates_frd == tuple(rates.tolist())
        assert got.imu_gyro_frd == tuple((rates + bias[6:9]).tolist())
        acc = np.add(f, bias[9:12]) + r.accel_noise_m_s2 * m[3:6]
        assert got.imu_accel_frd == tuple(acc.tolist())
        assert model.visible(t) is None or model.visible(t).time_s <= t


class _Config:
    true_params_path = None
    seed = 0
    truth = True
    lockstep = True


def test_a_new_rotor_command_is_quantized_at_once():
    params = ParamSet.defaults().replace(SIM_MOT_STEPS=100)
    sensing = Sensing(params, _Config(), None, 1, 1)
    om = 1000.0
    for cmd in ([500.0, 500.0, 500.0, 500.0], [500.0] * 4, [503.0, 498.0, 777.0, 0.0], [500.0] * 4):
        c = np.array(cmd)
        np.testing.assert_array_equal(sensing.actuated(c, om, om), quantize_command(c, om, 100))
    # the rotors' own top speed (--true-params) changes the result as well
    c = np.array([503.0] * 4)
    np.testing.assert_array_equal(
        sensing.actuated(c, om, 1100.0), quantize_command(c, om, 100, 1.1)
    )


def test_sensor_truth_is_the_snapshot_s_own_fields():
    rng = np.random.default_rng(4)
    names = ("quad_position_ned", "quad_velocity_ned", "euler", "rates_frd", "specific_force_frd")
    for _ in range(200):
        x, qdd = rng.uniform(-3.0, 3.0, 16), rng.uniform(-20.0, 20.0, 8)
        fused, plain = (
            Snapshot(0.5, x.copy(), qdd.copy(), np.zeros(4), 1.3, 0.2, 9.81) for _ in range(2)
        )
        got = sensor_truth(fused)
        assert got == tuple(getattr(plain, n) for n in names)
        for n in (*names, "_rot", "_xl", "_ql"):  # stored for the messages, as read alone
            assert fused.__dict__[n] == getattr(plain, n)
        assert sensor_truth(fused) == got  # a second call reads the stored ones
