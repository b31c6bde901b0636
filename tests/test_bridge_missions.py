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


def test_the_tabulated_star_is_the_star_moved_to_the_start(plant):
    # The flight samples the star from a table (the star itself costs ~250 us a sample); the
    # table is the star centred on the origin, translated: within 1e-5 m and 1e-3 rad/s of
    # the star built at the start point, at any time, and shared between flights of a plant.
    spec = MissionSpec.from_arg("star")
    start = np.array([0.3, -0.2, 1.1])
    table, duration = spec.build(plant, start)
    star, star_duration = spec.build(plant, start, tabulated=False)
    assert duration == pytest.approx(star_duration)
    np.testing.assert_allclose(table.initial_state, star.initial_state, atol=1e-9)
    for t in np.linspace(0.0, duration, 97):
        a, b = table.sample(float(t)), star.sample(float(t))
        np.testing.assert_allclose(a.x_d, b.x_d, atol=1e-5)
        np.testing.assert_allclose(a.u_d, b.u_d, atol=1e-3)
    again, _ = spec.build(plant, start + 1.0)
    assert again.t_s is table.t_s  # the same table, moved
    np.testing.assert_allclose(
        again.x_d[:, list(PAYLOAD_POSITION)] - table.x_d[:, list(PAYLOAD_POSITION)], 1.0
    )
