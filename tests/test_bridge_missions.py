"""Mission specifications: files, validation, and references built at the start point."""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadpayload.bridge.flight.config import FlightError
from quadpayload.bridge.flight.mission import MissionSpec
from quadpayload.sim.plant.state import PAYLOAD_POSITION


def _file(tmp_path, data):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(data))
    return str(p)


def test_named_missions():
    assert MissionSpec.from_arg("step").kind == "step"
    assert MissionSpec.from_arg("star").kind == "star"


def test_file_sets_the_fields(tmp_path):
    spec = MissionSpec.from_arg(_file(tmp_path, {"kind": "step", "offset_m": [0, 0, 1],
                                                 "duration_s": 8}))  # fmt: skip
    assert spec.offset_m == (0.0, 0.0, 1.0) and spec.duration_s == 8.0


@pytest.mark.parametrize("data, match", [
    ({"kind": "loop"}, "kind"),
    ({"offset_m": [1, 2]}, "offset_m"),
    ({"offset_m": "abc"}, "offset_m"),
    ({"offset_m": [1, None, 2]}, "offset_m"),
    ({"duration_s": "10"}, "duration_s"),
    ({"duration_s": -1}, "duration_s"),
    ({"hold_s": True}, "hold_s"),
    ({"radius_m": 0}, "radius_m"),
    ({"speed": 3}, "unknown key"),
    ([1, 2], "JSON object"),
])  # fmt: skip
def test_bad_files_are_one_flight_error_naming_the_field(tmp_path, data, match):
    with pytest.raises(FlightError, match=match) as info:
        MissionSpec.from_arg(_file(tmp_path, data))
    assert "\n" not in str(info.value)


def test_missing_file_and_bad_json(tmp_path):
    with pytest.raises(FlightError, match="No such file"):
        MissionSpec.from_arg(str(tmp_path / "nope.json"))
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(FlightError, match="not JSON"):
        MissionSpec.from_arg(str(tmp_path / "bad.json"))


def test_step_is_relative_to_the_start(plant):
    ref, duration = MissionSpec().build(plant, np.array([1.0, 2.0, 3.0]))
    assert duration == 10.5
    np.testing.assert_allclose(ref.sample(0.0).x_d[PAYLOAD_POSITION], [1, 2, 3])
    np.testing.assert_allclose(ref.sample(0.5).x_d[PAYLOAD_POSITION], [0, 3, 4])


def test_star_starts_where_the_payload_is(plant):
    start = np.array([-1.0, 1.0, 3.0])
    ref, duration = MissionSpec(kind="star").build(plant, start)
    np.testing.assert_allclose(ref.sample(0.0).x_d[PAYLOAD_POSITION], start, atol=1e-12)
    np.testing.assert_allclose(ref.sample(duration).x_d[PAYLOAD_POSITION], start, atol=1e-9)
