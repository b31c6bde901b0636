"""Reading and writing QGroundControl / PX4 ``.params`` files.

The format is one parameter a line, tab-separated::

    # Vehicle-Id Component-Id Name Value Type
    1	1	QP_MASS_PAY	0.05	9

Type is the MAV_PARAM_TYPE code (6 = INT32, 9 = REAL32). Comment and blank lines are kept in
place, and values are written in the shortest form that reads back to the same float32, so a
file written by :func:`write_params` reads and writes back byte for byte.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from quadpayload.firmware_params.errors import ParamFileError
from quadpayload.firmware_params.schema import MAX_NAME_LENGTH, SCHEMA, ParamSpec, ParamType

HEADER_LINE = "# Vehicle-Id Component-Id Name Value Type"


def to_real32(value: float) -> float:
    """Round ``value`` to the nearest float32, as PX4 stores REAL32 parameters."""
    return float(np.float32(value))


def format_value(value: float, ptype: ParamType) -> str:
    """Shortest text that reads back to the same INT32 / float32 value."""
    if ptype is ParamType.INT32:
        return str(int(value))
    text = np.format_float_positional(np.float32(value), unique=True, trim="-")
    return text


def check_value(spec: ParamSpec, value: float) -> float | int:
    """Validate ``value`` against ``spec``; return it in its stored form.

    Raises
    ------
    ParamFileError
        If the value is non-finite, not an integer for INT32, or outside range.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ParamFileError(f"value {value!r} is not a number", name=spec.name)
    if not math.isfinite(float(value)):
        raise ParamFileError(f"value {value!r} is not finite", name=spec.name)
    if spec.type is ParamType.INT32:
        if float(value) != int(value):
            raise ParamFileError(f"value {value!r} is not an integer (INT32)", name=spec.name)
        stored: float | int = int(value)
    else:
        stored = to_real32(float(value))
    if spec.allowed is not None and stored not in spec.allowed:
        allowed = ", ".join(str(v) for v in spec.allowed)
        raise ParamFileError(f"value {stored} is not one of {allowed}", name=spec.name)
    lo, hi = to_real32(spec.minimum), to_real32(spec.maximum)
    if not lo <= stored <= hi:
        raise ParamFileError(
            f"value {stored} is outside the range {spec.minimum:g} .. {spec.maximum:g}"
            f"{' ' + spec.unit if spec.unit else ''}",
            name=spec.name,
        )
    return stored


@dataclass(frozen=True)
class ParamSet(Mapping[str, float]):
    """A validated, immutable set of parameter values (schema defaults filled in).

    Behaves as a read-only mapping from name to value (int for INT32, float for REAL32).
    Use :meth:`replace` to get a changed copy; every value is validated on the way in.
    """

    values: Mapping[str, float | int]
    source: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", dict(self.values))

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.values)

    def __len__(self) -> int:
        return len(self.values)

    def type_of(self, name: str) -> ParamType:
        """MAV_PARAM_TYPE of parameter ``name``."""
        return SCHEMA[name].type

    def replace(self, **changes: float) -> ParamSet:
        """Return a copy with ``changes`` applied (each validated against the schema)."""
        values = dict(self.values)
        for name, value in changes.items():
            spec = SCHEMA.get(name)
            if spec is None:
                raise ParamFileError("unknown parameter", name=name)
            values[name] = check_value(spec, value)
        return ParamSet(values, self.source)

    @classmethod
    def defaults(cls) -> ParamSet:
        """Every parameter at its schema default (the paper's airframe)."""
        return cls({s.name: check_value(s, s.default) for s in SCHEMA.values()}, None)


@dataclass
class ParamFile:
    """A ``.params`` file's content: its lines (comments kept) and the parameter values."""

    lines: list[str | tuple[int, int, str]] = field(default_factory=list)
    """Each entry a raw comment/blank line, or (vehicle_id, component_id, name)."""
    params: ParamSet = field(default_factory=ParamSet.defaults)


def parse_params(text: str, path: str | Path | None = None, *, strict: bool = True) -> ParamFile:
    """Parse the text of a ``.params`` file.

    Parameters
    ----------
    text
        File content.
    path
        Used only in error messages.
    strict
        If true (default), an unknown parameter name is an error; if false it is skipped
        (useful for a full PX4 dump, which carries hundreds of parameters we do not use).

    Raises
    ------
    ParamFileError
        Naming the file, line and parameter, for a truncated line, a non-numeric value,
        an unknown or over-long name, a duplicate, a type mismatch, a value out of range, or
        a missing required parameter.
    """
    lines: list[str | tuple[int, int, str]] = []
    values: dict[str, float | int] = {}
    seen_at: dict[str, int] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if not stripped or stripped.startswith("#"):
            lines.append(raw)
            continue
        fields = raw.split("\t") if "\t" in raw else raw.split()
        fields = [f.strip() for f in fields]
        if len(fields) != 5:
            raise ParamFileError(
                f"expected 5 fields (Vehicle-Id Component-Id Name Value Type), got {len(fields)}",
                path=path,
                line=lineno,
                name=fields[2] if len(fields) > 2 else None,
            )
        sys_txt, comp_txt, name, value_txt, type_txt = fields
        try:
            sys_id, comp_id, type_code = int(sys_txt), int(comp_txt), int(type_txt)
        except ValueError:
            raise ParamFileError(
                "vehicle id, component id and type must be integers",
                path=path,
                line=lineno,
                name=name,
            ) from None
        if len(name) > MAX_NAME_LENGTH:
            raise ParamFileError(
                f"name is {len(name)} characters long; MAVLink allows at most 16",
                path=path,
                line=lineno,
                name=name,
            )
        spec = SCHEMA.get(name)
        if spec is None:
            if strict:
                raise ParamFileError("unknown parameter", path=path, line=lineno, name=name)
            continue
        if name in seen_at:
            raise ParamFileError(
                f"duplicate: already given on line {seen_at[name]}",
                path=path,
                line=lineno,
                name=name,
            )
        if type_code != spec.type:
            raise ParamFileError(
                f"type {type_code} does not match the schema's "
                f"{spec.type.name} ({spec.type.value})",
                path=path,
                line=lineno,
                name=name,
            )
        try:
            value: float = int(value_txt) if spec.type is ParamType.INT32 else float(value_txt)
        except ValueError:
            kind = "an integer" if spec.type is ParamType.INT32 else "a number"
            raise ParamFileError(
                f"value {value_txt!r} is not {kind}", path=path, line=lineno, name=name
            ) from None
        try:
            values[name] = check_value(spec, value)
        except ParamFileError as exc:
            raise ParamFileError(exc.message, path=path, line=lineno, name=name) from None
        seen_at[name] = lineno
        lines.append((sys_id, comp_id, name))

    missing = [s.name for s in SCHEMA.values() if s.required and s.name not in values]
    if missing:
        raise ParamFileError(
            f"missing required parameter{'s' if len(missing) > 1 else ''}: {', '.join(missing)}",
            path=path,
            name=missing[0],
        )
    for spec in SCHEMA.values():
        values.setdefault(spec.name, check_value(spec, spec.default))
    return ParamFile(lines, ParamSet(values, None if path is None else str(path)))


def read_params(path: str | Path, *, strict: bool = True) -> ParamFile:
    """Read and validate a ``.params`` file (see :func:`parse_params`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParamFileError(f"cannot read: {exc.strerror}", path=path) from None
    except UnicodeDecodeError:
        raise ParamFileError("not a UTF-8 text file", path=path) from None
    return parse_params(text, path, strict=strict)


def render_params(pf: ParamFile, *, sys_id: int = 1, comp_id: int = 1) -> str:
    """Render a :class:`ParamFile` as text.

    Parameters present in ``pf.params`` but not among ``pf.lines`` are appended in schema
    order, so a file made from defaults is complete.
    """
    out: list[str] = []
    written: set[str] = set()
    for entry in pf.lines:
        if isinstance(entry, str):
            out.append(entry)
            continue
        sid, cid, name = entry
        out.append(_param_line(sid, cid, name, pf.params[name]))
        written.add(name)
    for name in SCHEMA:
        if name not in written and name in pf.params:
            out.append(_param_line(sys_id, comp_id, name, pf.params[name]))
    return "\n".join(out) + "\n"


def _param_line(sys_id: int, comp_id: int, name: str, value: float) -> str:
    ptype = SCHEMA[name].type
    return f"{sys_id}\t{comp_id}\t{name}\t{format_value(value, ptype)}\t{int(ptype)}"


def write_params(path: str | Path, pf: ParamFile) -> None:
    """Write ``pf`` to ``path`` atomically (a crash leaves the old file or the new one)."""
    atomic_write_text(path, render_params(pf))


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file, fsync and rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        if path.exists():  # keep the file's mode (mkstemp creates 0600)
            os.fchmod(fd, path.stat().st_mode & 0o7777)
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def default_header() -> list[str]:
    """Comment lines written at the top of a new file."""
    return [
        "# Onboard parameters for Vehicle 1",
        "#",
        "# Stack: quadpayload (PX4-compatible)",
        "#",
        HEADER_LINE,
    ]
