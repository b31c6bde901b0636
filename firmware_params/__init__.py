"""Airframe parameters shared by the simulated vehicle and the bridge (bottom floor)."""

from quadpayload.firmware_params.airframe import DEFAULT_PARAMS_PATH, Airframe, Rotor
from quadpayload.firmware_params.errors import (
    ModelError,
    ParamFileError,
    QuadPayloadError,
    SingularConfigurationError,
)
from quadpayload.firmware_params.paramfile import (
    ParamFile,
    ParamSet,
    atomic_write_text,
    parse_params,
    read_params,
    render_params,
    write_params,
)
from quadpayload.firmware_params.rate_loop import RateLoopParams
from quadpayload.firmware_params.schema import PHYSICS_PARAMS, SCHEMA, ParamSpec, ParamType

__all__ = [
    "DEFAULT_PARAMS_PATH",
    "PHYSICS_PARAMS",
    "SCHEMA",
    "Airframe",
    "ModelError",
    "ParamFile",
    "ParamFileError",
    "ParamSet",
    "ParamSpec",
    "ParamType",
    "QuadPayloadError",
    "RateLoopParams",
    "Rotor",
    "SingularConfigurationError",
    "atomic_write_text",
    "parse_params",
    "read_params",
    "render_params",
    "write_params",
]
