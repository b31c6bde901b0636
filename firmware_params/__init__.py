"""Airframe parameters shared by the simulated vehicle and the bridge (bottom floor)."""

from .airframe import DEFAULT_PARAMS_PATH, Airframe, Rotor
from .errors import ModelError, ParamFileError, QuadPayloadError, SingularConfigurationError
from .paramfile import (
    ParamFile,
    ParamSet,
    atomic_write_text,
    parse_params,
    read_params,
    render_params,
    write_params,
)
from .schema import PHYSICS_PARAMS, SCHEMA, ParamSpec, ParamType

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
    "Rotor",
    "SingularConfigurationError",
    "atomic_write_text",
    "parse_params",
    "read_params",
    "render_params",
    "write_params",
]
