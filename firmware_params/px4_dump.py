"""A full PX4 parameter dump (``.params``, QGroundControl's format), every name kept.

:func:`firmware_params.read_params` reads the parameters this project knows and validates
them against the schema. A stock PX4 serves hundreds more (BAT_*, EKF2_*, MPC_*, ...);
:func:`read_param_dump` keeps all of them as (name, value, MAV_PARAM_TYPE), checking only
the format (five fields, an id of at most 16 characters, INT32 or REAL32, a finite number of
that type, no duplicate), so a simulator can serve them as PX4 would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from quadpayload.firmware_params.errors import ParamFileError
from quadpayload.firmware_params.schema import MAX_NAME_LENGTH, ParamType


@dataclass(frozen=True)
class DumpEntry:
    """One parameter of a dump: name, value (int for INT32), MAV_PARAM_TYPE."""

    name: str
    value: float | int
    ptype: ParamType


def parse_param_dump(text: str, path: str | Path | None = None) -> list[DumpEntry]:
    """Parse a ``.params`` text keeping every parameter, in file order.

    Raises
    ------
    ParamFileError
        Naming the line, for a malformed line, a bad type or value, a duplicate.
    """
    out: list[DumpEntry] = []
    seen: dict[str, int] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in (raw.split("\t") if "\t" in raw else raw.split())]
        if len(fields) != 5:
            raise ParamFileError(f"expected 5 fields, got {len(fields)}", path=path, line=lineno)
        _sys, _comp, name, value_txt, type_txt = fields
        if not name or len(name) > MAX_NAME_LENGTH:
            raise ParamFileError("name must have 1 to 16 characters", path=path, line=lineno,
                                 name=name or None)  # fmt: skip
        if name in seen:
            raise ParamFileError(f"duplicate: already given on line {seen[name]}", path=path,
                                 line=lineno, name=name)  # fmt: skip
        try:
            ptype = ParamType(int(type_txt))
        except ValueError:
            raise ParamFileError(f"type {type_txt!r} is not INT32 (6) or REAL32 (9)", path=path,
                                 line=lineno, name=name) from None  # fmt: skip
        try:
            value: float | int = int(value_txt) if ptype is ParamType.INT32 else float(value_txt)
        except ValueError:
            raise ParamFileError(f"value {value_txt!r} is not an {ptype.name} number", path=path,
                                 line=lineno, name=name) from None  # fmt: skip
        if not math.isfinite(value) or (ptype is ParamType.INT32 and not -(2**31) <= value < 2**31):
            raise ParamFileError(f"value {value_txt!r} is out of range", path=path, line=lineno,
                                 name=name)  # fmt: skip
        seen[name] = lineno
        out.append(DumpEntry(name, value, ptype))
    return out


def read_param_dump(path: str | Path) -> list[DumpEntry]:
    """Read a PX4 parameter dump (see :func:`parse_param_dump`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParamFileError(f"cannot read: {exc.strerror}", path=path) from None
    except UnicodeDecodeError:
        raise ParamFileError("not a UTF-8 text file", path=path) from None
    return parse_param_dump(text, path)
