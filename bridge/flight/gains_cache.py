"""Gains on disk, keyed by design and airframe hash, and the live re-synthesis worker."""

from __future__ import annotations

import concurrent.futures
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from quadpayload.bridge.flight.config import FlightError
from quadpayload.bridge.flight.priority import normal_priority
from quadpayload.firmware_params import Airframe, QuadPayloadError

log = logging.getLogger(__name__)


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "quadpayload" / "gains"


class GainsCache:
    """Synthesized gains on disk, one JSON file per (design, airframe hash).

    Parameters
    ----------
    directory
        Where the files live (created on the first store).
    synthesize
        ``synthesize(design, airframe) -> DesignResult``; by default
        :func:`quadpayload.bridge.control.flight_designs.synthesize_named` (the paper's
        designs and ``robust-mixed``).
    """

    def __init__(
        self, directory: str | Path | None = None, synthesize: Callable[..., Any] | None = None
    ) -> None:
        self.directory = Path(directory) if directory else default_cache_dir()
        self._synthesize = synthesize

    def path(self, design: str, airframe: Airframe) -> Path:
        return self.directory / f"{design}-{airframe.params_hash()[:16]}.json"

    def load(self, design: str, airframe: Airframe) -> Any | None:
        """The cached result, or None (absent, unreadable, or for another airframe/design)."""
        from quadpayload.bridge.control.flight_designs import name_of
        from quadpayload.bridge.control.robust import load_gains

        path = self.path(design, airframe)
        if not path.exists():
            return None
        try:
            result = load_gains(path)
        except QuadPayloadError as exc:
            log.warning("ignoring unreadable gains cache %s: %s", path, exc)
            return None
        if result.airframe_hash != airframe.params_hash() or name_of(result) != design:
            log.warning("gains cache %s is for another airframe or design; ignored", path)
            return None
        return result

    def get(self, design: str, airframe: Airframe) -> tuple[Any, bool]:
        """(result, came_from_cache): load, or synthesize and store."""
        cached = self.load(design, airframe)
        if cached is not None:
            return cached, True
        synth = self._synthesize
        if synth is None:
            from quadpayload.bridge.control.flight_designs import synthesize_named as synth
        result = synth(design, airframe)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            result.save(self.path(design, airframe))
        except OSError as exc:
            log.warning("cannot store gains in %s: %s", self.directory, exc)
        return result, False


def prepare_resynthesis(design: str, airframe: Airframe) -> float:
    """Synthesize once so that :mod:`quadpayload.bridge.control.synthesis` holds the built LMI
    problem; return s.

    A live re-synthesis then only re-solves it with new numbers (about 2 s for ``mixed``
    instead of about 5 s with the problem construction).
    """
    from quadpayload.bridge.control.flight_designs import AUGMENTED
    from quadpayload.bridge.control.synthesis import synthesize

    t0 = time.monotonic()
    if design in AUGMENTED:
        # The polytopic LMIs are built per solve (nothing to keep): a live re-synthesis of
        # robust-mixed takes minutes (benchmarks/synthesis.py --vertices).
        return 0.0
    synthesize(design, airframe)
    return time.monotonic() - t0


def resynthesis_worker(
    design: str, airframe: Airframe, timeout_s: float = 300.0
) -> concurrent.futures.ProcessPoolExecutor:
    """A one-process pool for live re-synthesis, with the LMI problem already built.

    A re-synthesis in a thread of the bridge shares the GIL with the 250 Hz loop (measured
    in lockstep: 6.3 s instead of 2.7 s); in its own process it only shares the CPU. The
    worker is spawned (not forked: the parent may hold sockets and threads) at normal
    priority and prepared with :func:`prepare_resynthesis` before this returns.

    Raises
    ------
    FlightError
        If the preparation fails or takes longer than ``timeout_s``.
    """
    import multiprocessing

    pool = concurrent.futures.ProcessPoolExecutor(
        1, mp_context=multiprocessing.get_context("spawn"), initializer=normal_priority
    )
    try:
        pool.submit(prepare_resynthesis, design, airframe).result(timeout=timeout_s)
    except Exception as exc:  # noqa: BLE001 - the reason goes into the message
        pool.shutdown(wait=False, cancel_futures=True)
        raise FlightError(
            f"could not prepare live re-synthesis: {exc}; use --no-resynthesis"
        ) from None
    return pool
