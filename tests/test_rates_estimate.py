"""The rates flight's estimator wiring (``fly --output rates`` on the estimate): rate setpoints
are not rotor speeds, so the filter predicts with the ESCs' measured speeds alone.

ESC_STATUS messages go through the dialect's real encoding and decoding.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadpayload.bridge.flight.state_estimate import EstimatedState
from quadpayload.sim.plant.model import Plant, hover
from quadpayload.sim.wire.dialect import mavlink as mav

RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


@pytest.fixture
def plant(airframe):
    return Plant.from_airframe(airframe)


def _esc(t_s: float, omega_px4_rad_s) -> object:
    """ESC_STATUS from system 1 at sample time t_s, as a receiver decodes it."""
    rpm = [int(round(w * RAD_S_TO_RPM)) for w in omega_px4_rad_s]
    msg = mav.MAVLink_esc_status_message(0, int(round(t_s * 1e6)), rpm, [0.0] * 4, [0.0] * 4)
    data = msg.pack(mav.MAVLink(None, srcSystem=1, srcComponent=1))
    return mav.MAVLink(None).parse_buffer(bytes(data))[0]


def _state(plant, esc_only: bool) -> EstimatedState:
    af = plant.airframe
    return EstimatedState.build(plant, hover(plant).u0, af.model_order, "mavlink", system_id=1,
                                omega_max_rad_s=af.omega_max_rad_s,
                                esc_only=esc_only)  # fmt: skip


def test_the_flight_waits_for_esc_status_and_then_predicts_with_it(plant):
    est = _state(plant, esc_only=True)
    assert "ESC_STATUS" in est.not_ready()
    af = plant.airframe
    w_px4 = np.array([610.0, 620.0, 630.0, 640.0])
    est.on_message(_esc(1.0, w_px4))
    assert est.esc_samples == 1
    assert "ESC_STATUS" not in (est.not_ready() or "")
    # the filter's rotor speeds are the measured ones (model order), commands or not
    est.command_sent(1.001, np.full(4, 1.0))  # a rate setpoint: not taken
    w_model = w_px4[list(af.model_order)]
    np.testing.assert_allclose(est.estimator.rotors.speed(1.01), w_model, atol=0.06)


def test_a_motor_flight_takes_its_commands_as_rotor_speeds(plant):
    est = _state(plant, esc_only=False)
    assert "ESC_STATUS" not in est.not_ready()  # waits for the quad's sensors only
    est.command_sent(1.0, np.full(4, 0.5))
    np.testing.assert_allclose(est.estimator.rotors.speed(2.0),
                               0.5 * plant.airframe.omega_max_rad_s, rtol=1e-6)  # fmt: skip


def test_stale_esc_status_ends_a_rates_flight_with_its_reason(plant):
    est = _state(plant, esc_only=True)
    est.on_message(_esc(1.0, [600.0] * 4))
    est.clock.stamp(1.2)
    assert "ESC_STATUS" not in (est.health() or "")
    est.clock.stamp(1.3)  # 300 ms behind the newest reading: beyond the 250 ms bound
    reason = est.health()
    assert reason is not None and "ESC_STATUS stale" in reason
