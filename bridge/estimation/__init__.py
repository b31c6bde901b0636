"""State estimation on the companion: the payload's state from what a real airframe measures.

Pure math, no I/O: :class:`PayloadEstimator` (an EKF on the paper's 8-DOF model with a fusion
horizon, rollback for late readings, gating and health bounds), its configuration
(:mod:`.config`), the rotor-speed input model (:mod:`.rotors`) and the compiled kernels
(:mod:`.kernels`). The bridge's wiring (messages -> readings, the state the law gets) lives in
:mod:`quadpayload.bridge.flight.state_estimate`.
"""

from quadpayload.bridge.estimation.config import (
    EstimatorConfig,
    EstimatorConfigError,
    ProcessNoise,
    SensorNoise,
)
from quadpayload.bridge.estimation.estimator import PayloadEstimator
from quadpayload.bridge.estimation.readings import (
    ACCEL,
    ATTITUDE,
    BODY_RATES,
    CABLE,
    KIND_NAMES,
    QUAD_POS,
    QUAD_VEL,
    Counters,
    Estimate,
    EstimatorError,
    Reading,
)

__all__ = [
    "ACCEL", "ATTITUDE", "BODY_RATES", "CABLE", "KIND_NAMES", "QUAD_POS", "QUAD_VEL",
    "Counters", "Estimate", "EstimatorConfig", "EstimatorConfigError", "EstimatorError",
    "PayloadEstimator", "ProcessNoise", "Reading", "SensorNoise",
]  # fmt: skip
