"""Moved to :mod:`quadpayload.sim.plant.sensing.realism` (the bridge's campaigns run the same
models); re-exported here so the vehicle's import paths hold."""

from quadpayload.sim.plant.sensing.realism import (  # noqa: F401
    HARSH,
    IDEAL,
    PARAM_NAMES,
    REALISM_LEVELS,
    Realism,
    apply_realism,
    preset,
    realism_of,
)
