"""The vehicle's services: each handles exactly the messages it declares, none twice."""

from __future__ import annotations

from collections import Counter

from quadpayload.sim.vehicle.runtime import (
    SERVICE_MESSAGES,
    SERVICES,
    VehicleConfig,
    VehicleRuntime,
)


def test_each_service_handles_exactly_the_messages_it_declares_and_no_two_share_one():
    vehicle = VehicleRuntime(VehicleConfig(links=()))
    try:
        for service in SERVICES:
            assert set(service(vehicle).handlers()) == set(service.MESSAGES), service.__name__
        assert [m for m, n in Counter(SERVICE_MESSAGES).items() if n > 1] == []
    finally:
        vehicle.close()
