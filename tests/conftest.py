"""Shared fixtures and the ``slow`` mark (skipped unless ``--run-slow``)."""

from __future__ import annotations

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--run-slow", action="store_true", help="also run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def airframe():
    from quadpayload.firmware_params import Airframe

    return Airframe.paper()


@pytest.fixture(scope="session")
def plant(airframe):
    from quadpayload.sim.plant.model import Plant

    return Plant.from_airframe(airframe)


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the vehicle's kernels once, here, before any test starts a vehicle process.

    numba keeps them on disk (``cache=True``), so every ``quadpayload sim`` a test starts
    then loads them in milliseconds. On a fresh checkout the first vehicle would otherwise
    compile them itself, 15-30 s on a loaded 2-core machine, inside that test's wait for its
    first telemetry.
    """
    import socket

    from quadpayload.sim.vehicle.flight_controller import Spawn
    from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        link = f"udpout:127.0.0.1:{sink.getsockname()[1]}"
        VehicleRuntime(VehicleConfig(links=(link,), spawn=Spawn(kind="hover"))).close()
