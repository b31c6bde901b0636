"""Moved to :mod:`quadpayload.sim.plant.sensing.cable_encoder` (the bridge's campaigns run the same
models); re-exported here so the vehicle's import paths hold."""

from quadpayload.sim.plant.sensing.cable_encoder import (  # noqa: F401
    CABLE_SENSOR_COMPONENT,
    STATUS_VALID,
    CableEncoder,
    CableReading,
    cable_direction_frd,
    direction_frd,
    joint_angles,
    quantize_angle,
)
