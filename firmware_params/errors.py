"""The project's exception hierarchy.

Every error a user can cause derives from :class:`QuadPayloadError`, so command-line entry
points can print one clear line instead of a stack trace. The classes live at the bottom
floor (``quadpayload.firmware_params``) so that ``sim`` and ``bridge`` can share them without
importing upward.
"""

from __future__ import annotations

from pathlib import Path


class QuadPayloadError(Exception):
    """Base class for errors the user can act on."""


class ParamFileError(QuadPayloadError, ValueError):
    """A ``.params`` file (or one parameter in it) is malformed or out of range.

    Parameters
    ----------
    message
        What is wrong and what to change.
    path
        The file, if the parameters came from one.
    line
        1-based line number in that file, if known.
    name
        The parameter concerned, if known.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        line: int | None = None,
        name: str | None = None,
    ) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.name = name
        where = self.path or "<parameters>"
        if line is not None:
            where += f":{line}"
        if name:
            where += f": {name}"
        super().__init__(f"{where}: {message}")


class ModelError(QuadPayloadError, ValueError):
    """The plant model was asked for something it cannot give (e.g. a singular M(q))."""


class SingularConfigurationError(ModelError):
    """M(q) is singular at the requested state (cos(beta) = 0 or cos(theta) = 0)."""
