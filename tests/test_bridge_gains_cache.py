"""The gains cache: keyed by design and airframe hash, never serving another airframe's gains."""

from __future__ import annotations

import dataclasses

import numpy as np

from quadpayload.bridge.flight.gains_cache import GainsCache


class _Counting:
    """The real synthesis, counted (the cache must call it only on a miss)."""

    def __init__(self):
        from quadpayload.bridge.control.synthesis import synthesize

        self.synthesize = synthesize
        self.calls = []

    def __call__(self, design, airframe):
        self.calls.append((design, airframe.params_hash()))
        return self.synthesize(design, airframe)


def test_miss_synthesizes_and_stores_hit_loads(tmp_path, airframe):
    synth = _Counting()
    cache = GainsCache(tmp_path, synthesize=synth)
    first, cached = cache.get("lqr", airframe)
    assert not cached and len(synth.calls) == 1
    assert cache.path("lqr", airframe).exists()
    again, cached = cache.get("lqr", airframe)
    assert cached and len(synth.calls) == 1
    np.testing.assert_array_equal(again.K, first.K)


def test_another_airframe_or_design_is_a_miss(tmp_path, airframe):
    synth = _Counting()
    cache = GainsCache(tmp_path, synthesize=synth)
    cache.get("lqr", airframe)
    heavier = dataclasses.replace(airframe, payload_mass_kg=0.08)
    result, cached = cache.get("lqr", heavier)
    assert not cached and result.airframe_hash == heavier.params_hash()
    assert cache.path("lqr", heavier) != cache.path("lqr", airframe)
    assert cache.load("h2", airframe) is None


def test_a_file_for_another_airframe_under_the_right_name_is_ignored(tmp_path, airframe):
    synth = _Counting()
    cache = GainsCache(tmp_path, synthesize=synth)
    heavier = dataclasses.replace(airframe, payload_mass_kg=0.08)
    wrong, _ = cache.get("lqr", heavier)
    wrong.save(cache.path("lqr", airframe))  # e.g. copied by hand
    result, cached = cache.get("lqr", airframe)
    assert not cached and result.airframe_hash == airframe.params_hash()


def test_a_corrupt_file_is_replaced(tmp_path, airframe):
    cache = GainsCache(tmp_path, synthesize=_Counting())
    cache.path("lqr", airframe).parent.mkdir(parents=True, exist_ok=True)
    cache.path("lqr", airframe).write_text("{not json")
    result, cached = cache.get("lqr", airframe)
    assert not cached and cache.load("lqr", airframe) is not None
