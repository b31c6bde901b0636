"""Ground contact of the hybrid model: no penetration, resting, Coulomb friction, the landed
detector, bad input, and the takeoff / lift / set-down flow a vehicle flies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadpayload.firmware_params import ModelError
from quadpayload.sim.plant.contact import ContactError, GroundParams
from quadpayload.sim.plant.hybrid import BodyState, HybridIntegrator
from quadpayload.sim.plant.model import hover
from quadpayload.sim.plant.state import ALPHA, BETA, PAYLOAD_POSITION

GEAR = GroundParams().gear_height_m


def collective(plant, thrust_n: float) -> np.ndarray:
    """Equal rotor speeds giving a total thrust, rad/s (a level quad gets no torque)."""
    return np.full(4, math.sqrt(max(thrust_n, 0.0) / float(np.sum(plant.airframe.kf))))


class TestPayloadOnTheGround:
    def test_dropped_payload_lands_at_the_free_fall_time_and_rests_without_bouncing(self, plant):
        mp, g = plant.params[0], plant.params[3]
        drop_m = 0.3
        bodies = BodyState((0.0, 0.0, GEAR), payload_position_m=(0.1, 0.0, drop_m))
        s = HybridIntegrator.from_bodies(plant, bodies)
        assert s.quad_on_ground and not s.payload_on_ground
        e0 = s.energy_j
        for _ in range(500):
            s.step(np.zeros(4), 1)
            assert s.payload_position_m[2] >= 0.0
        (event,) = s.events
        assert event.kind == "payload_touchdown"
        assert event.t_s == pytest.approx(math.sqrt(2 * drop_m / g), abs=1e-9)
        assert event.energy_lost_j == pytest.approx(mp * g * drop_m, rel=1e-9)
        assert s.payload_on_ground and s.payload_position_m[2] == 0.0
        assert np.array_equal(s.payload_velocity_m_s, np.zeros(3))
        assert s.energy_j == pytest.approx(e0 - mp * g * drop_m, rel=1e-9)

    def test_sliding_payload_stops_after_the_coulomb_distance(self, plant):
        g, mu, v0 = plant.params[3], GroundParams().friction_payload, 0.8
        bodies = BodyState(
            (0.0, 0.0, GEAR),
            payload_position_m=(-0.3, 0.0, 0.0),
            payload_velocity_m_s=(v0, 0.0, 0.0),
        )
        s = HybridIntegrator.from_bodies(plant, bodies)
        s.step(np.zeros(4), 1000)
        expected = -0.3 + v0**2 / (2 * mu * g)
        assert s.payload_position_m[0] == pytest.approx(expected, abs=v0 * s.dt_s)
        assert np.array_equal(s.payload_velocity_m_s, np.zeros(3))
        assert not s.events  # it never left the ground

    @pytest.mark.parametrize("ratio", [0.9, 1.2])
    def test_horizontal_force_below_static_friction_holds_above_it_slides(self, plant, ratio):
        mp, g, mu = plant.params[0], plant.params[3], GroundParams().friction_payload
        s = HybridIntegrator.on_ground(plant)
        s.ext_force_n = np.array([ratio * mu * mp * g, 0.0, 0.0])
        s.step(np.zeros(4), 400)
        x, v = s.payload_position_m[0], s.payload_velocity_m_s[0]
        if ratio < 1.0:
            assert x == 0.0 and v == 0.0
        else:
            a = (ratio - 1.0) * mu * g
            assert v == pytest.approx(a * s.t_s, rel=1e-9)
            assert x == pytest.approx(0.5 * a * s.t_s**2, rel=5e-3)
        assert s.payload_on_ground and s.payload_position_m[2] == 0.0


class TestQuadOnTheGround:
    def test_touchdown_is_plastic_then_friction_stops_the_quad(self, plant):
        g, mu = plant.params[3], 0.2
        ground = GroundParams(friction_quad=mu)
        h0, vx = 0.3, 1.0
        bodies = BodyState(
            (0.0, 0.0, h0), quad_velocity_m_s=(vx, 0.0, 0.0), euler_rate_rad_s=(0.5, 0.0, 0.2)
        )
        s = HybridIntegrator.from_bodies(plant, bodies, ground=ground)
        assert s.payload_on_ground and not s.quad_on_ground and not s.landed
        for _ in range(1000):
            s.step(np.zeros(4), 1)
            assert s.quad_position_m[2] >= GEAR
        touch = next(e for e in s.events if e.kind == "quad_touchdown")
        t_fall = math.sqrt(2 * (h0 - GEAR) / g)
        assert touch.t_s == pytest.approx(t_fall, abs=1e-9)
        v_after = vx - mu * g * t_fall  # friction impulse: mu times the normal impulse
        expected = vx * t_fall + v_after**2 / (2 * mu * g)
        assert s.quad_position_m[0] == pytest.approx(expected, abs=2 * vx * s.dt_s)
        assert s.quad_position_m[2] == GEAR and s.quad_on_ground and s.landed
        assert np.array_equal(s.quad_velocity_m_s, np.zeros(3))
        assert np.array_equal(s.euler_rate_rad_s, np.zeros(3))

    def test_gear_holds_the_attitude_against_rotor_torques_below_lift_off(self, plant):
        s = HybridIntegrator.on_ground(plant, yaw_rad=0.3)
        mq, g = plant.params[1], plant.params[3]
        u = collective(plant, 0.8 * mq * g) * np.array([1.1, 0.9, 1.0, 1.05])
        s.step(u, 500)
        assert np.array_equal(s.euler_rad, [0.0, 0.0, 0.3])
        assert s.quad_on_ground and s.landed and not s.events

    def test_landed_detector_has_hysteresis_both_ways(self, plant):
        mq, mp, g = plant.params[1], plant.params[0], plant.params[3]
        s = HybridIntegrator.on_ground(plant)
        assert s.landed
        s.step(collective(plant, 1.5 * mq * g), 1)
        assert not s.quad_on_ground and s.landed  # just lifted off: not yet cleared
        s.step(collective(plant, 1.5 * mq * g), 30)
        assert s.landed
        s.step(collective(plant, 1.5 * mq * g), 30)
        assert not s.landed
        while not s.quad_on_ground and s.t_s < 3.0:
            s.step(collective(plant, 0.5 * (mq + mp) * g), 1)
        assert s.quad_on_ground and not s.landed
        s.step(np.zeros(4), 150)
        assert not s.landed
        s.step(np.zeros(4), 60)
        assert s.landed


class TestBadInput:
    def test_non_finite_command_is_refused_and_nothing_moves(self, plant):
        h = hover(plant, position_m=(0.0, 0.0, 2.0))
        for s in (HybridIntegrator(plant, h.x0), HybridIntegrator.on_ground(plant)):
            x, omega = s.x.copy(), s.omega.copy()
            with pytest.raises(ModelError, match="NaN or inf"):
                s.step(np.array([np.nan, 700.0, 700.0, 700.0]), 10)
            s.ext_force_n = np.array([0.0, np.inf, 0.0])
            with pytest.raises(ModelError, match="NaN or inf"):
                s.step(h.u0, 10)
            assert np.array_equal(s.x, x) and np.array_equal(s.omega, omega) and s.t_s == 0.0

    def test_states_that_break_the_ground_or_the_cable_are_refused(self, plant):
        h = hover(plant, position_m=(0.0, 0.0, -0.1))
        with pytest.raises(ContactError, match="below the ground"):
            HybridIntegrator(plant, h.x0)
        HybridIntegrator(plant, h.x0, ground=None)  # without ground it is a valid state
        with pytest.raises(ContactError, match="QP_CABLE_LEN"):
            HybridIntegrator.from_bodies(
                plant, BodyState((0.0, 0.0, 2.0), payload_position_m=(0.0, 0.0, 1.4))
            )
        with pytest.raises(ContactError, match="gear height"):
            HybridIntegrator.from_bodies(
                plant, BodyState((0.0, 0.0, 0.01), payload_position_m=(0.0, 0.0, 0.0))
            )
        with pytest.raises(ContactError, match="friction_quad"):
            GroundParams(friction_quad=-0.1)
        with pytest.raises(ModelError, match="shape"):
            HybridIntegrator.on_ground(plant).step(np.zeros(3))


def fly_takeoff_and_landing(plant, payload_offset_m: float, climb_m_s: float, hold_m: float):
    """Collective-only flight from the ground: spin up, climb, hold, descend, land, idle.

    Returns the integrator and per-control-period records (t, dissipated energy, lowest
    clearance, cable stretch, swing angle, flags).
    """
    mq, mp, g = plant.params[1], plant.params[0], plant.params[3]
    s = HybridIntegrator.on_ground(plant, payload_offset_m=(payload_offset_m, 0.0), track_work=True)
    e0 = s.energy_j
    z_ref = s.quad_position_m[2]
    rows = []
    period, n = 0.004, 4  # 250 Hz control
    phase = "spin-up"
    while s.t_s < 30.0:
        q, v = s.quad_position_m, s.quad_velocity_m_s
        if phase == "spin-up" and s.t_s >= 0.5:
            phase = "climb"
        if phase == "climb" and z_ref >= hold_m:
            phase, t_hold = "hold", s.t_s
        if phase == "hold" and s.t_s >= t_hold + 2.0:
            phase = "descend"
        if phase == "descend" and s.landed:
            phase, t_idle = "idle", s.t_s
        if phase == "idle" and s.t_s >= t_idle + 0.5:
            break
        v_ref = {"climb": climb_m_s, "descend": -climb_m_s}.get(phase, 0.0)
        z_ref += v_ref * period
        if phase in ("spin-up", "idle"):
            thrust = 0.0
        else:
            thrust = (mq + mp) * (g + 4.0 * (z_ref - q[2]) + 3.0 * (v_ref - v[2]))
        s.step(collective(plant, thrust), n)
        rows.append(
            (
                s.t_s,
                e0 + s.input_work_j - s.energy_j,
                min(s.payload_position_m[2], s.quad_position_m[2] - GEAR),
                s.cable_distance_m - plant.params[2],
                s.swing_angle_rad,
                s.payload_on_ground,
                s.quad_on_ground,
            )
        )
    return s, rows


class TestTakeoffLiftAndSetDown:
    def test_vehicle_flow_lifts_the_payload_sets_it_down_and_lands_beside_it(self, plant):
        offset, climb = 0.1, 0.3
        s, rows = fly_takeoff_and_landing(plant, offset, climb, hold_m=1.2)
        t, dissipated, clearance, stretch, swing, p_ground, _ = np.array(rows).T
        assert clearance.min() >= 0.0, "something went below the ground"
        assert stretch.max() <= 1e-3
        assert np.all(np.diff(dissipated) >= -1e-9), "energy increased beyond the rotor work"
        assert dissipated[-1] > 0.0
        kinds = [e.kind for e in s.events]
        assert kinds == [
            "quad_liftoff",
            "jerk+payload_liftoff+taut",
            "slack+payload_touchdown",
            "quad_touchdown",
        ]
        assert all(e.energy_lost_j >= 0.0 for e in s.events)
        assert s.landed and s.quad_on_ground and s.payload_on_ground and not s.cable_taut
        # The payload was carried (off the ground for a while) and set down again.
        airborne = t[p_ground == 0]
        assert airborne.size and airborne[-1] - airborne[0] > 4.0
        # Peak swing after lift-off: the documented bound for a gentle climb (docs/ground.md).
        lift_t = next(e.t_s for e in s.events if "payload_liftoff" in e.kind)
        window = (t >= lift_t) & (t <= lift_t + 3.0)
        peak_deg = math.degrees(swing[window].max())
        bound_deg = math.degrees(math.asin(offset / plant.params[2])) + 0.5
        assert peak_deg <= bound_deg
        assert peak_deg >= bound_deg - 1.0  # the offset does make it swing

    def test_payload_straight_below_lifts_off_without_swing(self, plant):
        s, rows = fly_takeoff_and_landing(plant, 0.0, 0.5, hold_m=0.8)
        swing = np.array([r[4] for r in rows])
        assert swing.max() < 1e-9
        assert s.landed and s.payload_on_ground


class TestReadOuts:
    @pytest.mark.parametrize("offset", [(0.0, 0.0), (0.1, 0.0), (-0.2, 0.3)])
    def test_best_effort_paper_state_when_slack_points_the_cable_at_the_quad(self, plant, offset):
        s = HybridIntegrator.on_ground(plant, payload_offset_m=offset)
        x = s.x
        a, b = x[ALPHA], x[BETA]
        rho = np.array([-math.sin(b), -math.cos(a) * math.cos(b), math.sin(a) * math.cos(b)])
        np.testing.assert_allclose(x[PAYLOAD_POSITION], s.payload_position_m, atol=0)
        np.testing.assert_allclose(
            s.payload_position_m + s.cable_distance_m * rho, s.quad_position_m, atol=1e-12
        )
        if offset == (0.0, 0.0):
            assert (a, b) == (math.pi / 2, 0.0)
        assert not s.cable_taut and s.tension_n == 0.0


class TestDraggingAndRandomFlight:
    def test_quad_dragging_the_payload_along_the_ground_slides_it_without_hopping(self, plant):
        mq, lr, g = plant.params[1], plant.params[2], plant.params[3]
        bodies = BodyState((0.0, 0.0, 0.3), (0.5, 0.0, 0.0), payload_position_m=(0.0, 0.0, 0.0))
        s = HybridIntegrator.from_bodies(plant, bodies, track_work=True)
        e0, dissipated, grounded = s.energy_j, 0.0, 0
        for _ in range(1500):
            q, v = s.quad_position_m, s.quad_velocity_m_s
            s.step(collective(plant, mq * (g + 4.0 * (0.3 - q[2]) - 3.0 * v[2])), 1)
            grounded += s.payload_on_ground
            assert s.payload_position_m[2] >= 0.0
            assert s.cable_distance_m <= lr + 1e-3
            d = e0 + s.input_work_j - s.energy_j
            assert d >= dissipated - 1e-9
            dissipated = max(dissipated, d)
        drag_jerks = sum(e.kind == "jerk" for e in s.events)
        hops = sum("payload_liftoff" in e.kind for e in s.events)
        assert drag_jerks > 300  # held taut along the ground step after step
        assert hops <= 3 and grounded > 0.9 * 1500  # it slides; it does not hop every step
        assert s.payload_position_m[0] > 0.15  # it was dragged

    @pytest.mark.parametrize("ratio", [0.98, 1.02])
    def test_payload_below_a_quad_at_the_cable_length_lifts_only_if_thrust_exceeds_total_weight(
        self, plant, ratio
    ):
        mq, mp, lr, g = plant.params[1], plant.params[0], plant.params[2], plant.params[3]
        s = HybridIntegrator.from_bodies(plant, BodyState((0.0, 0.0, lr)), omega=np.zeros(4))
        assert s.payload_on_ground and not s.quad_on_ground
        u = collective(plant, ratio * (mq + mp) * g)
        for _ in range(1000):
            s.step(u, 1)
            assert s.cable_distance_m <= lr + 1e-12
            if ratio < 1.0:
                assert s.payload_on_ground
        if ratio < 1.0:
            # The cable holds the quad at its length above the resting payload.
            assert s.quad_position_m[2] == pytest.approx(lr, abs=1e-12)
            assert s.quad_velocity_m_s[2] == 0.0
        else:
            assert s.cable_taut and not s.payload_on_ground
            rise = 0.5 * (ratio - 1.0) * g * s.t_s**2  # both accelerate at (F - M g) / M
            assert s.payload_position_m[2] == pytest.approx(rise, rel=0.02)

    @pytest.mark.parametrize("seed", range(6))
    def test_random_flight_near_the_ground_keeps_the_invariants(self, plant, seed, caplog):
        mq, mp, lr, g = plant.params[1], plant.params[0], plant.params[2], plant.params[3]
        rng = np.random.default_rng(seed)
        z_q = GEAR + rng.uniform(0.0, 0.6)
        d = rng.normal(size=3)
        d *= rng.uniform(0.05, 0.45) / np.linalg.norm(d)
        xp = np.array([0.0, 0.0, z_q]) - d
        xp[2] = abs(xp[2])
        bodies = BodyState(
            (0.0, 0.0, z_q),
            tuple(rng.normal(0.0, 0.5, 3)),
            tuple(rng.normal(0.0, 0.05, 3)),
            tuple(rng.normal(0.0, 0.3, 3)),
            tuple(xp),
            tuple(rng.normal(0.0, 0.5, 3)),
        )
        s = HybridIntegrator.from_bodies(plant, bodies, track_work=True)
        e0, dissipated = s.energy_j, 0.0
        for _ in range(300):
            thrust = rng.uniform(0.3, 1.3) * (mq + mp) * g
            s.ext_force_n = rng.normal(0.0, 0.2, 3) if rng.uniform() < 0.2 else np.zeros(3)
            s.step(collective(plant, thrust) * (1.0 + rng.normal(0.0, 0.002, 4)), 4)
            assert s.payload_position_m[2] >= 0.0 and s.quad_position_m[2] >= GEAR
            assert s.cable_distance_m <= lr + 1e-3
            d = e0 + s.input_work_j - s.energy_j
            assert d >= dissipated - 1e-6, "energy increased beyond the rotor and wind work"
            dissipated = max(dissipated, d)
        assert len(s.events) > 0
        assert "finished by projection" not in caplog.text
