"""Every realism model of one vehicle, and what the runtime asks of them each telemetry pass.

The runtime (:mod:`quadpayload.sim.vehicle.runtime`) calls :meth:`SensorSuite.wants` once per
tick, builds the truth snapshot when a stream or a model needs it, hands it to
:meth:`SensorSuite.take`, and reads back the estimate (for the estimator-like messages), the
ESC reading and the encoder readings that became visible.
"""

from __future__ import annotations

import numpy as np

from quadpayload.sim.plant.sensing.cable_encoder import (
    CableEncoder,
    CableReading,
    cable_direction_frd,
)
from quadpayload.sim.plant.sensing.esc import EscReading, EscTelemetry
from quadpayload.sim.plant.sensing.estimate import EstimateModel, EstimateSample
from quadpayload.sim.plant.sensing.processes import generators
from quadpayload.sim.plant.sensing.realism import Realism
from quadpayload.sim.plant.sensing.truth import truth_fields
from quadpayload.sim.plant.sensing.wind import Wind, is_calm
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
)
from quadpayload.sim.vehicle.telemetry import NOT_YET, Snapshot

_ESTIMATE_FIELDS = (
    "est_rate_hz", "est_latency_s", "pos_noise_m", "pos_rw_m_sqrt_s", "vel_noise_m_s",
    "att_noise_rad", "att_rw_rad_sqrt_s", "gyro_noise_rad_s", "gyro_rw_rad_s_sqrt_s",
    "accel_noise_m_s2", "accel_rw_m_s2_sqrt_s",
)  # fmt: skip


class SensorSuite:
    """The estimate, the cable encoder, the ESC telemetry and the wind.

    Parameters
    ----------
    realism
        The ``SIM_*`` values.
    seed
        Seed of every model's noise (one stream each).
    """

    def __init__(self, realism: Realism, seed: int) -> None:
        self._rngs = generators(seed)
        self.configure(realism)

    def configure(self, realism: Realism) -> None:
        """(Re)build the models for new ``SIM_*`` values; the noise streams continue."""
        r = self.realism = realism
        g = self._rngs
        exact = all(getattr(r, name) == 0 for name in _ESTIMATE_FIELDS)
        # An exact, immediate estimate is the truth: the messages are built from it directly.
        self.estimate = None if exact else EstimateModel(r, g["estimate"], g["imu"])
        self.cable = CableEncoder(r, g["cable"])
        self.esc = EscTelemetry(r, g["esc"])
        self.esc_exact = r.esc_rate_hz == 0 and r.esc_noise_rpm == 0
        self.wind = None if is_calm(r) else Wind.from_realism(r, g["wind"])

    def wants(self, now_s: float, streams_due: bool) -> tuple[bool, bool, bool]:
        """Which models sample now (estimate, encoder, ESC); a rate of 0 samples whenever a
        stream is due. Call once per tick: it advances the samplers."""
        est = self.estimate is not None and (
            self.estimate.sampler.period_s == 0
            and streams_due
            or self.estimate.sampler.period_s > 0
            and self.estimate.due(now_s)
        )
        cbl = _due(self.cable.sampler, self.cable.due, now_s, streams_due)
        esc = _due(self.esc.sampler, self.esc.due, now_s, streams_due)
        return est, cbl, esc

    def take(self, snap, wants: tuple[bool, bool, bool], omega_px4_rad_s: np.ndarray) -> None:
        """Sample the models that want it from the truth snapshot ``snap``."""
        est, cbl, esc = wants
        t = snap.time_s
        if est:
            self.estimate.sample_of(t, *sensor_truth(snap))
        if cbl:
            x = snap._xl
            self.cable.sample(t, cable_direction_frd(x[ALPHA], x[BETA], snap._rot))
        if esc:
            self.esc.sample(t, omega_px4_rad_s)

    def estimate_at(self, now_s: float) -> EstimateSample | object | None:
        """The sample the estimator messages carry now: None for the truth (exact model),
        :data:`NOT_YET` before the first sample is old enough."""
        if self.estimate is None:
            return None
        e = self.estimate.visible(now_s)
        return NOT_YET if e is None else e

    def esc_reading(self) -> EscReading | None:
        return self.esc.latest

    def cable_readings(self, now_s: float) -> list[CableReading]:
        return self.cable.ready(now_s)


#: What :func:`sensor_truth` stores.
_SENSOR_NAMES = frozenset(("_xl", "_ql", "_rot", "quad_position_ned", "quad_velocity_ned",
                           "euler", "rates_frd", "specific_force_frd"))  # fmt: skip


def sensor_truth(snap: Snapshot) -> tuple[tuple[float, float, float], ...]:
    """The :class:`Snapshot`'s ``quad_position_ned``, ``quad_velocity_ned``, ``euler``,
    ``rates_frd`` and ``specific_force_frd`` in one pass, each stored in the snapshot as its
    own first access would store it (with ``_xl``, ``_ql``, ``_rot``).

    What the estimate model reads at every sample (250 Hz):
    :func:`quadpayload.sim.plant.sensing.truth.truth_fields`, the same expressions as the
    attributes' (bitwise the same values, tests/test_sensor_streams.py) with the sines
    computed once and no call per attribute.
    """
    d = snap.__dict__
    if not _SENSOR_NAMES.isdisjoint(d):  # some were read already: theirs, as they are
        return (snap.quad_position_ned, snap.quad_velocity_ned, snap.euler,
                snap.rates_frd, snap.specific_force_frd)  # fmt: skip
    x, q = snap.x.tolist(), snap.qdd.tolist()
    pos, vel, euler, rates, force, rot = truth_fields(x, q, snap.cable_length_m,
                                                      snap.gravity_m_s2)  # fmt: skip
    d.update(_xl=x, _ql=q, _rot=rot, quad_position_ned=pos, quad_velocity_ned=vel,
             euler=euler, rates_frd=rates, specific_force_frd=force)  # fmt: skip
    return pos, vel, euler, rates, force


def _due(sampler, due, now_s: float, streams_due: bool) -> bool:
    return streams_due if sampler.period_s == 0 else due(now_s)
