"""The designs the bridge can fly, by name, and the law that runs each.

``h2``, ``hinf``, ``mixed`` and ``lqr`` are the paper's nominal designs
(:func:`quadpayload.bridge.control.synthesis.synthesize`, 4 x 19 gains run by
:class:`~quadpayload.bridge.control.law.TrackingLaw`); ``robust-mixed`` is the mixed design
of ``designs/robust.toml`` on the rotor-lag / delay-augmented model, polytopic over payload
mass, cable length and rotor lag (:func:`quadpayload.bridge.control.robust.synthesize_augmented`,
run by :class:`~quadpayload.bridge.control.augmented_law.AugmentedLaw`). Its synthesis takes
minutes (8 vertices), so the certified gains for the shipped airframe are shipped beside the
TOML (``designs/robust-mixed.json``) and used when the airframe's hash matches; another
airframe gets them synthesized (and cached by the flight's gains cache).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from quadpayload.bridge.control.errors import GainsFileError, SynthesisError
from quadpayload.firmware_params import Airframe

log = logging.getLogger(__name__)

DESIGN_DIR = Path(__file__).with_name("designs")
#: Names the bridge accepts (``quadpayload fly --design``).
FLIGHT_DESIGNS: tuple[str, ...] = ("robust-mixed", "mixed", "hinf", "h2", "lqr")
#: The default flight design: certified on the shipped airframe (tests/test_robust.py).
DEFAULT_FLIGHT_DESIGN = "robust-mixed"
#: Named augmented designs: name -> (LMI design, configuration file).
AUGMENTED: dict[str, tuple[str, str]] = {"robust-mixed": ("mixed", "robust.toml")}


def name_of(result: Any) -> str:
    """The flight design name a gains result answers to."""
    return getattr(result, "name", None) or result.design


def shipped_gains(name: str, airframe: Airframe) -> Any | None:
    """The shipped certified gains of a named design for this airframe, or None."""
    from quadpayload.bridge.control.robust import AugmentedResult

    path = DESIGN_DIR / f"{name}.json"
    if name not in AUGMENTED or not path.exists():
        return None
    try:
        result = AugmentedResult.load(path)
    except GainsFileError as exc:  # pragma: no cover - a broken install
        log.warning("ignoring shipped gains %s: %s", path, exc)
        return None
    if result.airframe_hash != airframe.params_hash():
        return None
    return result


def synthesize_named(name: str, airframe: Airframe) -> Any:
    """Gains of a named flight design for an airframe (shipped when they fit).

    Raises
    ------
    SynthesisError
        For an unknown name (and whatever the synthesis raises).
    """
    if name not in FLIGHT_DESIGNS:
        raise SynthesisError(
            f"unknown flight design {name!r}; choose one of {', '.join(FLIGHT_DESIGNS)}"
        )
    if name in AUGMENTED:
        import dataclasses

        from quadpayload.bridge.control.design import load_design_config
        from quadpayload.bridge.control.robust import synthesize_augmented

        shipped = shipped_gains(name, airframe)
        if shipped is not None:
            return shipped
        design, toml = AUGMENTED[name]
        log.warning("synthesizing %s for this airframe: several minutes (8 vertices)", name)
        result = synthesize_augmented(design, airframe, load_design_config(DESIGN_DIR / toml))
        return dataclasses.replace(result, name=name)
    from quadpayload.bridge.control.synthesis import synthesize

    return synthesize(name, airframe)


def make_flight_law(gains: Any, law_config: Any, airframe: Airframe, *, prefilter: bool = True):
    """The law that runs ``gains`` in flight, behind the set-point prefilter if asked."""
    from quadpayload.bridge.control.augmented_law import make_law
    from quadpayload.bridge.control.prefilter import Prefilter, PrefilteredLaw

    aug = getattr(gains, "augmentation", None)
    law = make_law(gains.K, aug, law_config)
    if prefilter:
        law = PrefilteredLaw(law, Prefilter.for_airframe(airframe))
    return law
