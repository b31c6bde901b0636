"""Moved to :mod:`quadpayload.sim.plant.sensing.esc` (the bridge's campaigns run the same
models); re-exported here so the vehicle's import paths hold."""

from quadpayload.sim.plant.sensing.esc import (  # noqa: F401
    RAD_S_TO_RPM,
    EscReading,
    EscTelemetry,
)
