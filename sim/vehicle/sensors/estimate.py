"""Moved to :mod:`quadpayload.sim.plant.sensing.estimate` (the bridge's campaigns run the same
models); re-exported here so the vehicle's import paths hold."""

from quadpayload.sim.plant.sensing.estimate import (  # noqa: F401
    EstimateModel,
    EstimateSample,
    QuadTruth,
)
