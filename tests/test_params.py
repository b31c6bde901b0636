"""QGroundControl .params files: round trip, schema, and clear errors for bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadpayload.firmware_params import (
    DEFAULT_PARAMS_PATH,
    SCHEMA,
    Airframe,
    ParamFileError,
    ParamSet,
    ParamType,
    parse_params,
    read_params,
    render_params,
    write_params,
)
from quadpayload.firmware_params.paramfile import ParamFile
from quadpayload.firmware_params.schema import render_markdown_table

DOCS = Path(__file__).resolve().parents[1] / "docs" / "parameters.md"


def _shipped_lines() -> list[str]:
    return DEFAULT_PARAMS_PATH.read_text().splitlines()


def _with_line_replaced(name: str, new_line: str | None) -> str:
    out = []
    for line in _shipped_lines():
        if line.split("\t")[2:3] == [name]:
            if new_line is not None:
                out.append(new_line)
        else:
            out.append(line)
    return "\n".join(out) + "\n"


def _line_of(text: str, name: str) -> int:
    for n, line in enumerate(text.splitlines(), start=1):
        if f"\t{name}\t" in line:
            return n
    raise AssertionError(name)


class TestRoundTrip:
    def test_shipped_file_round_trips_byte_for_byte(self, tmp_path):
        original = DEFAULT_PARAMS_PATH.read_bytes()
        pf = read_params(DEFAULT_PARAMS_PATH)
        out = tmp_path / "copy.params"
        write_params(out, pf)
        assert out.read_bytes() == original

    def test_shipped_file_gives_every_schema_parameter(self):
        pf = read_params(DEFAULT_PARAMS_PATH)
        written = {e[2] for e in pf.lines if isinstance(e, tuple)}
        assert written == set(SCHEMA)

    @settings(max_examples=60, deadline=None)
    @given(st.data())
    def test_any_valid_parameter_set_round_trips(self, data):
        changes = {}
        for name in data.draw(st.lists(st.sampled_from(sorted(SCHEMA)), max_size=8, unique=True)):
            spec = SCHEMA[name]
            if spec.allowed is not None:
                changes[name] = data.draw(st.sampled_from(spec.allowed))
            elif spec.type is ParamType.INT32:
                changes[name] = data.draw(st.integers(int(spec.minimum), int(spec.maximum)))
            else:
                lo, hi = float(np.float32(spec.minimum)), float(np.float32(spec.maximum))
                changes[name] = data.draw(
                    st.floats(lo, hi, allow_nan=False, width=32, allow_subnormal=False)
                )
        params = ParamSet.defaults().replace(**changes)
        text = render_params(ParamFile([], params))
        again = parse_params(text)
        assert dict(again.params) == dict(params)
        assert render_params(again) == text

    def test_comments_and_blank_lines_are_kept(self):
        text = "# my notes\n\n" + DEFAULT_PARAMS_PATH.read_text()
        assert render_params(parse_params(text)) == text

    def test_write_is_atomic_and_leaves_no_temporary_files(self, tmp_path):
        out = tmp_path / "a.params"
        write_params(out, read_params(DEFAULT_PARAMS_PATH))
        assert [p.name for p in tmp_path.iterdir()] == ["a.params"]

    def test_a_failed_write_keeps_the_old_file(self, tmp_path):
        out = tmp_path / "a.params"
        out.write_text("old")
        pf = read_params(DEFAULT_PARAMS_PATH)
        # A comment that renders but cannot be encoded: the failure comes while the file is
        # being written, after it was opened (a writer that truncates the target first, or
        # leaves its temporary file behind, fails here).
        pf.lines.insert(0, "# \ud800 a lone surrogate")
        with pytest.raises(UnicodeEncodeError):
            write_params(out, pf)
        assert out.read_text() == "old"
        assert [p.name for p in tmp_path.iterdir()] == ["a.params"]


class TestErrorsNameFileLineAndParameter:
    def _error(self, tmp_path, text: str) -> ParamFileError:
        path = tmp_path / "bad.params"
        path.write_text(text)
        with pytest.raises(ParamFileError) as info:
            read_params(path)
        assert str(path) in str(info.value)
        return info.value

    def test_truncated_line(self, tmp_path):
        text = _with_line_replaced("QP_MASS_PAY", "1\t1\tQP_MASS_PAY\t0.05")
        err = self._error(tmp_path, text)
        assert err.line == _line_of(text, "QP_MASS_PAY") and err.name == "QP_MASS_PAY"
        assert "expected 5 fields" in str(err)

    def test_non_numeric_value(self, tmp_path):
        text = _with_line_replaced("QP_CABLE_LEN", "1\t1\tQP_CABLE_LEN\tlong\t9")
        err = self._error(tmp_path, text)
        assert err.line == _line_of(text, "QP_CABLE_LEN") and "not a number" in str(err)

    def test_non_integer_for_int32(self, tmp_path):
        text = _with_line_replaced("COM_OBL_RC_ACT", "1\t1\tCOM_OBL_RC_ACT\t4.5\t6")
        assert "not an integer" in str(self._error(tmp_path, text))

    def test_unknown_name(self, tmp_path):
        text = DEFAULT_PARAMS_PATH.read_text() + "1\t1\tQP_NO_SUCH\t1\t9\n"
        err = self._error(tmp_path, text)
        assert err.name == "QP_NO_SUCH" and "unknown parameter" in str(err)
        assert err.line == len(text.splitlines())

    def test_unknown_names_may_be_skipped_for_a_full_px4_dump(self, tmp_path):
        path = tmp_path / "px4.params"
        path.write_text(DEFAULT_PARAMS_PATH.read_text() + "1\t1\tMPC_XY_P\t0.95\t9\n")
        assert "MPC_XY_P" not in read_params(path, strict=False).params

    def test_name_over_16_characters(self, tmp_path):
        text = DEFAULT_PARAMS_PATH.read_text() + "1\t1\tQP_THIS_NAME_IS_LONG\t1\t9\n"
        err = self._error(tmp_path, text)
        assert "16" in str(err) and err.name == "QP_THIS_NAME_IS_LONG"

    def test_duplicate(self, tmp_path):
        text = DEFAULT_PARAMS_PATH.read_text() + "1\t1\tQP_GRAVITY\t9.81\t9\n"
        err = self._error(tmp_path, text)
        assert "duplicate" in str(err) and str(_line_of(text, "QP_GRAVITY")) in str(err)

    def test_value_out_of_range(self, tmp_path):
        text = _with_line_replaced("QP_MASS_QUAD", "1\t1\tQP_MASS_QUAD\t-1\t9")
        err = self._error(tmp_path, text)
        assert "outside the range" in str(err) and err.name == "QP_MASS_QUAD"

    def test_value_not_in_enumeration(self, tmp_path):
        # PX4's values are 0 .. 7 (0-3 are taken as Hold by the simulator); 8 is none of them.
        text = _with_line_replaced("COM_OBL_RC_ACT", "1\t1\tCOM_OBL_RC_ACT\t8\t6")
        assert "not one of 0, 1, 2, 3, 4, 5, 6, 7" in str(self._error(tmp_path, text))

    def test_wrong_type_code(self, tmp_path):
        text = _with_line_replaced("QP_GRAVITY", "1\t1\tQP_GRAVITY\t9.8\t6")
        assert "does not match" in str(self._error(tmp_path, text))

    def test_nan_value(self, tmp_path):
        text = _with_line_replaced("QP_IXX", "1\t1\tQP_IXX\tnan\t9")
        assert "not finite" in str(self._error(tmp_path, text))

    def test_missing_required_parameter(self, tmp_path):
        text = _with_line_replaced("QP_CABLE_LEN", None)
        err = self._error(tmp_path, text)
        assert "missing required parameter" in str(err) and "QP_CABLE_LEN" in str(err)

    def test_unreadable_or_missing_file(self, tmp_path):
        with pytest.raises(ParamFileError, match="cannot read"):
            read_params(tmp_path / "nope.params")
        binary = tmp_path / "bin.params"
        binary.write_bytes(b"\xff\xfe\x00")
        with pytest.raises(ParamFileError, match="UTF-8"):
            read_params(binary)

    def test_replace_validates_values(self):
        with pytest.raises(ParamFileError, match="outside the range"):
            ParamSet.defaults().replace(QP_MASS_PAY=1e9)
        with pytest.raises(ParamFileError, match="unknown"):
            ParamSet.defaults().replace(QP_NOPE=1.0)


class TestAirframe:
    def test_shipped_airframe_is_the_papers(self):
        af = Airframe.paper()
        assert af.quad_mass_kg == pytest.approx(0.55) and af.payload_mass_kg == pytest.approx(0.05)
        assert af.cable_length_m == pytest.approx(0.5) and af.gravity_m_s2 == pytest.approx(9.8)
        np.testing.assert_allclose(af.kf, 3.0e-6, rtol=1e-7)
        np.testing.assert_allclose(af.inertia_kg_m2, (2.3032e-3, 2.8560e-3, 4.5958e-3), rtol=1e-6)
        kM = abs(af.rotors[0].moment_ratio_m) * af.kf[0] / 0.17
        assert kM == pytest.approx(1.1393e-7, rel=1e-6)

    def test_model_rotor_order_follows_the_geometry(self):
        # Paper rotors (front, left, rear, right) are PX4 quad-+ motors 3, 2, 4, 1.
        assert Airframe.paper().model_order == (2, 1, 3, 0)

    def test_airframe_is_frozen_and_hash_tracks_physics(self):
        af = Airframe.paper()
        with pytest.raises(AttributeError):
            af.payload_mass_kg = 1.0  # type: ignore[misc]
        heavier = Airframe.from_params(ParamSet.defaults().replace(QP_MASS_PAY=0.1))
        assert heavier.params_hash() != af.params_hash()
        assert Airframe.from_params(ParamSet.defaults()).params_hash() == af.params_hash()

    def test_rotor_on_the_body_axis_is_refused(self):
        params = ParamSet.defaults().replace(CA_ROTOR0_PX=0.0, CA_ROTOR0_PY=0.0)
        with pytest.raises(ParamFileError, match="CA_ROTOR0"):
            Airframe.from_params(params)


def test_docs_table_is_rendered_from_the_schema():
    assert DOCS.exists(), "docs/parameters.md is missing"
    assert render_markdown_table() in DOCS.read_text(), (
        "docs/parameters.md is out of date: regenerate the table with `quadpayload params --table`"
    )


def test_schema_names_fit_mavlink_and_defaults_are_in_range():
    for spec in SCHEMA.values():
        assert len(spec.name) <= 16
        assert spec.minimum <= spec.default <= spec.maximum
