"""The control package's errors: each message says what to change."""

from __future__ import annotations

from quadpayload.firmware_params import QuadPayloadError

__all__ = [
    "CertificateFailedError",
    "DesignConfigError",
    "GainsFileError",
    "InfeasibleDesignError",
    "SynthesisError",
]


class SynthesisError(QuadPayloadError, ValueError):
    """A design could not be made; the message says what to change."""


class InfeasibleDesignError(SynthesisError):
    """The LMI set is infeasible; the message names the set and the bound to relax."""


class CertificateFailedError(SynthesisError):
    """The solver returned a solution whose gain fails an independent check."""


class GainsFileError(QuadPayloadError, ValueError):
    """A gains JSON file is malformed (shape, non-finite entries, unknown design...)."""


class DesignConfigError(QuadPayloadError, ValueError):
    """A design configuration (or its TOML file) is malformed or out of range."""
