"""Moved to :mod:`quadpayload.sim.plant.sensing.actuators` (the bridge's campaigns run the same
models); re-exported here so the vehicle's import paths hold."""

from quadpayload.sim.plant.sensing.actuators import (  # noqa: F401
    quantize_command,
    rotors_with_error,
)
