"""Property tests (hypothesis) for every parser the project wrote: ``.params`` files, design
configurations, mission files, the dialect's own message, and the logs.

Each parser, given anything, returns a valid result or raises the project's error with a
one-line message; it never raises anything else.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadpayload.firmware_params import (
    DEFAULT_PARAMS_PATH,
    SCHEMA,
    ParamFileError,
    ParamType,
    QuadPayloadError,
)
from quadpayload.firmware_params.paramfile import check_value, parse_params, render_params
from quadpayload.sim.wire.dialect import mavlink as qp

FAST = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
SHIPPED = Path(DEFAULT_PARAMS_PATH).read_text()
SHIPPED_LINES = SHIPPED.splitlines()
DATA_LINES = [i for i, line in enumerate(SHIPPED_LINES) if line and not line.startswith("#")]

# Keys without control characters: a quoted TOML key may hold a newline, which the design
# loader would print as is (noted in docs/reliability.md, not asserted here).
_key = st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=8)
_json = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**6), 10**6) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_key, inner, max_size=4),
    max_leaves=10,
)  # fmt: skip


def _one_line(exc: BaseException) -> None:
    assert "\n" not in str(exc).strip()


# ---------------------------------------------------------------------------- .params
@FAST
@given(st.text(max_size=400))
def test_any_text_parses_or_is_refused_with_a_param_file_error(text):
    try:
        pf = parse_params(text, "x.params")
    except ParamFileError as exc:
        _one_line(exc)
        assert str(exc).startswith("x.params")
    else:
        assert all(math.isfinite(pf.params[k]) for k in pf.params)


@FAST
@given(
    st.sampled_from(DATA_LINES),
    st.integers(0, 4),
    st.text(st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), max_size=12),
)
def test_a_damaged_field_of_the_shipped_file_is_refused_naming_its_line(index, field, junk):
    lines = list(SHIPPED_LINES)
    cells = lines[index].split("\t")
    cells[field] = junk
    lines[index] = "\t".join(cells)
    try:
        pf = parse_params("\n".join(lines), "f.params")
    except ParamFileError as exc:
        _one_line(exc)
        # the damaged line, or a line/parameter it made missing or duplicated
        assert exc.line in (index + 1, None) or "already given" in exc.message
        return
    name = SHIPPED_LINES[index].split("\t")[2]
    text = junk.strip()
    entries = [e for e in pf.lines if isinstance(e, tuple) and e[2] == name]
    if field == 0 and text.startswith("#"):
        # A "#" in front comments the line out (the format's rule, QGC's too): kept as the
        # comment it now is, the parameter not read from it (a required one is refused above).
        assert lines[index] in pf.lines and not entries
        return
    # The damaged field happened to be valid (e.g. "1" for "1", " 9" for "9"): then the file
    # means exactly what the field now says, and nothing else changed.
    assert len(entries) == 1, f"line {index + 1} ({name}) accepted but not read"
    entry = entries[0]
    if field in (0, 1):
        assert entry[field] == int(text)
    elif field == 2:
        assert text == name  # any other name is unknown or a duplicate
    elif field == 3:
        spec = SCHEMA[name]
        written = int(text) if spec.type is ParamType.INT32 else float(text)
        assert pf.params[name] == check_value(spec, written)
    else:
        assert int(text) == SCHEMA[name].type
    shipped = parse_params(SHIPPED).params
    assert {k: v for k, v in pf.params.items() if k != name} == {
        k: v for k, v in shipped.items() if k != name
    }


@FAST
@given(st.floats(0.05, 5.0), st.floats(0.01, 2.0), st.floats(0.1, 3.0))
def test_render_then_parse_gives_the_same_parameters(m_quad, m_pay, length):
    pf = parse_params(SHIPPED)
    changed = type(pf)(pf.lines, pf.params.replace(QP_MASS_QUAD=m_quad, QP_MASS_PAY=m_pay,
                                                   QP_CABLE_LEN=length))  # fmt: skip
    again = parse_params(render_params(changed))
    assert dict(again.params) == dict(changed.params)


# ---------------------------------------------------------------------------- design
@FAST
@given(_json)
def test_any_data_is_a_design_config_or_a_design_config_error(data):
    from quadpayload.bridge.control.design import DesignConfig, DesignConfigError, config_from_dict

    try:
        cfg = config_from_dict(data)
    except DesignConfigError as exc:
        _one_line(exc)
    else:
        assert isinstance(cfg, DesignConfig)
        _assert_config_says(cfg, data)


@FAST
@given(st.sampled_from(["h2", "hinf", "lqr", "scaling", "decay_rate_1_s", "constraints"]),
       st.dictionaries(st.sampled_from(["position", "velocity", "alpha", "input", "h2",
                                        "position_m", "input_max_rad_s", "initial_error"]),
                       st.floats() | st.integers() | st.text(max_size=3)
                       | st.lists(st.floats(), max_size=20), max_size=3))  # fmt: skip
def test_any_section_values_are_accepted_or_refused_with_a_design_config_error(section, values):
    from quadpayload.bridge.control.design import DesignConfigError, config_from_dict

    try:
        cfg = config_from_dict({section: values})
    except DesignConfigError as exc:
        _one_line(exc)
    else:
        _assert_config_says(cfg, {section: values})


def _assert_config_says(cfg, data: dict) -> None:
    """An accepted configuration holds exactly what ``data`` wrote; what it left out keeps
    the documented defaults, and its plain-data form reads back to the same configuration."""
    from quadpayload.bridge.control.design import DesignConfig, config_from_dict

    assert isinstance(data, dict), f"{data!r} accepted as a configuration"
    written = cfg.to_dict()
    for key, value in data.items():
        if isinstance(value, dict):
            for name, v in value.items():
                assert name in written.get(key, {}), f"{key}.{name} accepted but not kept"
                _assert_same(written[key][name], v, f"{key}.{name}")
        else:
            _assert_same(written.get(key), value, key)
    defaults = DesignConfig()
    for section in ("h2", "hinf", "lqr", "constraints", "scaling", "decay_rate_1_s"):
        if section not in data:
            assert getattr(cfg, section) == getattr(defaults, section), section
    assert config_from_dict(written) == cfg


def _assert_same(got, given, where: str) -> None:
    if isinstance(given, dict):
        assert isinstance(got, dict) and set(got) == set(given), where
        for k in given:
            _assert_same(got[k], given[k], f"{where}.{k}")
    elif isinstance(given, list | tuple):
        assert isinstance(got, list | tuple) and len(got) == len(given), (where, got, given)
        for a, b in zip(got, given, strict=True):
            _assert_same(a, b, where)
    else:
        assert got == given, (where, got, given)


# ---------------------------------------------------------------------------- missions
# Regression: wrongly typed mission values used to raise ValueError/TypeError.
@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(
    st.dictionaries(
        st.sampled_from(
            ["kind", "offset_m", "step_at_s", "duration_s", "radius_m", "segment_s", "hold_s"]
        ),
        _json,
        max_size=4,
    )
)
def test_any_mission_object_is_a_mission_or_a_flight_error(tmp_path_factory, data):
    from quadpayload.bridge.flight.mission import MissionSpec

    path = tmp_path_factory.mktemp("m") / "m.json"
    path.write_text(json.dumps(data))
    try:
        spec = MissionSpec.from_arg(str(path))
    except QuadPayloadError as exc:
        _one_line(exc)
        return
    numbers = [spec.step_at_s, spec.duration_s, spec.radius_m, spec.segment_s, spec.hold_s,
               *spec.offset_m]  # fmt: skip
    assert all(isinstance(v, int | float) and math.isfinite(v) for v in numbers)
    assert len(spec.offset_m) == 3


# ---------------------------------------------------------------------------- dialect
_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@FAST
@given(st.integers(0, 2**64 - 1), st.lists(_f32, min_size=6, max_size=6), st.data())
def test_payload_state_survives_encode_and_parse(t_us, xyz, data):
    cls = qp.MAVLink_payload_state_message
    values = [t_us]
    for name, ftype in zip(cls.fieldnames[1:], cls.fieldtypes[1:], strict=True):
        if len(values) <= 6 and ftype == "float":
            values.append(xyz[len(values) - 1])
        else:
            values.append(data.draw(_f32 if ftype == "float" else st.integers(0, 255), name))
    msg = cls(*values)
    enc, dec = qp.MAVLink(None, 1, 1), qp.MAVLink(None, 255, 190)
    got = dec.parse_buffer(bytes(msg.pack(enc)))
    assert got is not None and len(got) == 1 and got[0].get_type() == "PAYLOAD_STATE"
    for name, value in zip(cls.fieldnames, values, strict=True):
        assert getattr(got[0], name) == value


@FAST
@given(st.binary(max_size=600))
def test_the_robust_parser_never_raises_on_any_bytes(data):
    dec = qp.MAVLink(None, 255, 190)
    dec.robust_parsing = True
    for m in dec.parse_buffer(data) or []:
        assert m.get_type()


# ---------------------------------------------------------------------------- logs
# Regression: non-UTF-8 logs used to raise UnicodeDecodeError.
@FAST
@given(st.binary(max_size=300))
def test_the_internals_and_event_readers_refuse_any_bytes_with_their_error(tmp_path_factory, data):
    from quadpayload.bridge.flight.internals_log import (
        InternalsLogError,
        read_events,
        read_internals,
    )

    p = tmp_path_factory.mktemp("log") / "internals.csv"
    p.write_bytes(data)
    # 300 random bytes never hold the internals header line: always refused.
    with pytest.raises(InternalsLogError) as info:
        read_internals(p)
    _one_line(info.value)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        with pytest.raises(InternalsLogError) as info:
            read_events(p)
        _one_line(info.value)
        return
    # UTF-8: every line that is JSON is an event, in order; the others are dropped.
    expected = [json.loads(line) for line in text.splitlines() if _is_json(line)]
    assert json.dumps(read_events(p)) == json.dumps(expected)  # (dumps: NaN equals NaN)


def _is_json(line: str) -> bool:
    try:
        json.loads(line)
    except json.JSONDecodeError:
        return False
    return True


@FAST
@given(st.text(max_size=300))
def test_the_internals_reader_refuses_any_text_with_its_error(tmp_path_factory, text):
    from quadpayload.bridge.flight.internals_log import (
        InternalsLogError,
        read_events,
        read_internals,
    )

    p = tmp_path_factory.mktemp("log") / "internals.csv"
    p.write_text(text)
    with pytest.raises(InternalsLogError):
        read_internals(p)  # no valid header in random text
    assert isinstance(read_events(p), list)


@FAST
@given(st.lists(st.tuples(st.integers(0, 2**32 - 1), _f32), min_size=1, max_size=30))
def test_tlog_records_read_back_with_pymavlink_in_order(tmp_path_factory, samples):
    from pymavlink import mavutil

    from quadpayload.sim.wire.dialect import register_with_mavutil
    from quadpayload.sim.wire.tlog import TlogWriter

    register_with_mavutil()
    p = tmp_path_factory.mktemp("tlog") / "t.tlog"
    enc = qp.MAVLink(None, 1, 1)
    with TlogWriter(p) as w:
        for i, (t_ms, v) in enumerate(samples):
            w.write_packet(qp.MAVLink_attitude_message(t_ms, v, 0, 0, 0, 0, 0).pack(enc),
                           t_s=1.7e9 + i * 1e-3)  # fmt: skip
    log = mavutil.mavlink_connection(str(p), dialect="quadpayload")
    got = []
    for _ in range(len(samples) + 5):
        m = log.recv_match(type="ATTITUDE")
        if m is None:
            break
        got.append((m.time_boot_ms, m.roll))
    log.close()
    assert got == samples
