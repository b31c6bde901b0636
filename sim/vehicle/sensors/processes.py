"""Moved to :mod:`quadpayload.sim.plant.sensing.processes` (the bridge's campaigns run the same
models); re-exported here so the vehicle's import paths hold."""

from quadpayload.sim.plant.sensing.processes import (  # noqa: F401
    STREAMS,
    DelayLine,
    RateSampler,
    generators,
)
