"""The closed-loop simulator's loop delay: a command reaches the rotors exactly that late."""

from __future__ import annotations

import numpy as np
import pytest

from quadpayload.bridge.analysis.closed_loop import SimConfig, SimConfigError, simulate
from quadpayload.bridge.control.reference import StepReference
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe
from quadpayload.sim.plant.model import Plant
from quadpayload.sim.plant.state import ZP


class CommandStep:
    """An open-loop 'law': hover, then 20 rad/s more on every rotor from t_step_s on."""

    def __init__(self, hover: np.ndarray, t_step_s: float) -> None:
        self.hover, self.t_step_s = hover, t_step_s
        self.last_du = np.zeros(4)
        self.last_ebar = np.zeros(19)
        self.saturated = np.zeros(4, dtype=bool)

    def reset(self) -> None:
        pass

    def update(self, t_s, x, ref):
        return self.hover + (20.0 if t_s >= self.t_step_s - 1e-12 else 0.0)


@pytest.mark.parametrize("rate_hz, delay_s", [(250.0, 0.004), (250.0, 0.006), (500.0, 0.001)])
def test_delayed_run_is_the_undelayed_run_shifted(rate_hz, delay_s):
    plant = Plant.from_airframe(Airframe.from_file(DEFAULT_PARAMS_PATH))
    ref = StepReference(plant, target_m=(0.0, 0.0, 0.0))
    hover = ref.sample(0.0).u_d
    base = simulate(
        plant, CommandStep(hover, 0.1), ref, SimConfig(duration_s=0.3, control_rate_hz=1000.0)
    )
    late = simulate(
        plant,
        CommandStep(hover, 0.1),
        ref,
        SimConfig(duration_s=0.3, control_rate_hz=rate_hz, loop_delay_s=delay_s),
    )
    shift = int(round(delay_s * 1000.0))
    every = int(round(1000.0 / rate_hz))
    for k, t in enumerate(late.t_s):
        j = k * every - shift
        want = base.x[max(j, 0)]
        assert late.x[k] == pytest.approx(want, abs=1e-12), t
    # and the delay does move the response: the undelayed climb is ahead
    assert base.x[-1][ZP] > late.x[-1][ZP] + 1e-6


def test_negative_delay_is_refused():
    with pytest.raises(SimConfigError, match="loop_delay_s"):
        SimConfig(loop_delay_s=-0.001)
