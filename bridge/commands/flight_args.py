"""Options ``fly`` and ``demo`` share: the flight design and the state source."""

from __future__ import annotations

import argparse


def add_design_argument(parser: argparse.ArgumentParser) -> None:
    """``--design``: one of the flight designs (default robust-mixed)."""
    from quadpayload.bridge.control.flight_designs import DEFAULT_FLIGHT_DESIGN, FLIGHT_DESIGNS

    parser.add_argument(
        "--design",
        choices=FLIGHT_DESIGNS,
        default=DEFAULT_FLIGHT_DESIGN,
        help="flight design (default robust-mixed: the mixed design on the rotor-lag and "
        "delay model, robust over payload mass, cable length and rotor lag; mixed, hinf, h2 "
        "and lqr are the paper's nominal designs)",
    )


def add_state_source_argument(parser: argparse.ArgumentParser, help_text: str) -> None:
    """``--state-source estimate|truth`` (default estimate)."""
    from quadpayload.bridge.flight.config import STATE_SOURCES

    parser.add_argument("--state-source", choices=STATE_SOURCES, default=STATE_SOURCES[0],
                        help=help_text)  # fmt: skip
