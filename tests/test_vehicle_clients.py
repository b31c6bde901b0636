"""Real MAVLink clients against the vehicle: MAVSDK-Python (gRPC API, ``mavsdk-grpc``, with its
own mavsdk_server) and MAVProxy. Both are large installs (test extras); marked slow."""

from __future__ import annotations

import asyncio
import selectors
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from quadpayload.firmware_params import SCHEMA
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from tests.bridge_harness import stop_process
from tests.vehicle_support import HOVER, free_tcp_port, free_udp_port

# Real clients, as installed by the test extras; CI runs them (about a minute together).
pytestmark = pytest.mark.clients


def test_mavsdk_connects_reads_telemetry_and_params_and_arms():
    pytest.importorskip("mavsdk_grpc")
    from mavsdk_grpc import System

    port = free_udp_port()
    results: dict = {}

    async def session() -> None:
        drone = System(port=free_tcp_port())
        try:
            await asyncio.wait_for(drone.connect(system_address=f"udpin://127.0.0.1:{port}"), 30)

            async def first(stream):
                async for item in stream:
                    return item

            async def connected():
                async for state in drone.core.connection_state():
                    if state.is_connected:
                        return True

            results["connected"] = await asyncio.wait_for(connected(), 30)
            results["pv"] = await asyncio.wait_for(
                first(drone.telemetry.position_velocity_ned()), 20
            )
            results["att"] = await asyncio.wait_for(first(drone.telemetry.attitude_euler()), 20)
            results["odom"] = await asyncio.wait_for(first(drone.telemetry.odometry()), 20)
            results["sysid"] = await asyncio.wait_for(drone.param.get_param_int("MAV_SYS_ID"), 20)
            results["lat"] = await asyncio.wait_for(drone.param.get_param_int("SIH_LOC_LAT0"), 20)
            results["mass"] = await asyncio.wait_for(drone.param.get_param_float("QP_MASS_PAY"), 20)
            await asyncio.wait_for(drone.action.arm(), 20)  # raises unless ACCEPTED
            results["armed"] = True
        finally:
            drone._stop_mavsdk_server()

    vehicle = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{port}",), spawn=HOVER))
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        asyncio.run(asyncio.wait_for(session(), 120))
    finally:
        vehicle.stop()
        thread.join(5)
    assert results["connected"]
    assert results["pv"].position.down_m == pytest.approx(-2.5, abs=0.05)
    assert abs(results["att"].roll_deg) < 1.0
    # ODOMETRY through MAVSDK's telemetry plugin: the (nominal, centimetre-noisy) estimate.
    assert results["odom"].position_body.z_m == pytest.approx(-2.5, abs=0.05)
    assert results["odom"].time_usec > 0
    assert results["sysid"] == 1
    assert results["lat"] == 473977420  # byte-wise integer decoded by MAVSDK
    assert results["mass"] == pytest.approx(0.05)
    assert results["armed"]


def test_mavproxy_connects_and_fetches_all_parameters(tmp_path):
    pytest.importorskip("MAVProxy")
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    port = free_udp_port()
    vehicle = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{port}",), spawn=HOVER))
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    proc = subprocess.Popen(
        [
            sys.executable,
            exe,
            f"--master=udpin:127.0.0.1:{port}",
            "--daemon",
            "--non-interactive",
            "--default-modules=",
            f"--state-basedir={tmp_path}",
            "--cmd=module load param; param fetch",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
    )
    out = []
    try:
        deadline = time.monotonic() + 60
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        done = False
        while time.monotonic() < deadline and not done:
            if sel.select(timeout=1.0):
                line = proc.stdout.readline()
                if not line:
                    break
                out.append(line)
                done = f"{len(SCHEMA)} parameters" in line
    finally:
        stop_process(proc)
        vehicle.stop()
        thread.join(5)
    text = "".join(out)
    assert f"{len(SCHEMA)} parameters" in text, text[-2000:]


@pytest.mark.slow  # ~35 s of real-time flight: kept out of the default suite
def test_mavsdk_action_arm_takeoff_land_as_against_px4_sitl():
    """MAVSDK's action API against the landed spawn: arm, takeoff (MIS_TAKEOFF_ALT set through
    set_takeoff_altitude), land; the vehicle disarms by itself after landing."""
    pytest.importorskip("mavsdk_grpc")
    from mavsdk_grpc import System

    port = free_udp_port()
    results: dict = {}

    async def session() -> None:
        drone = System(port=free_tcp_port())
        try:
            await asyncio.wait_for(drone.connect(system_address=f"udpin://127.0.0.1:{port}"), 30)

            async def until(stream, condition):
                async for item in stream:
                    if condition(item):
                        return item

            await asyncio.wait_for(
                until(drone.core.connection_state(), lambda s: s.is_connected), 30
            )
            results["in_air_at_start"] = await asyncio.wait_for(
                until(drone.telemetry.in_air(), lambda _: True), 20
            )
            await asyncio.wait_for(drone.action.set_takeoff_altitude(2.0), 20)
            await asyncio.wait_for(drone.action.arm(), 20)
            await asyncio.wait_for(drone.action.takeoff(), 20)
            results["climbed"] = await asyncio.wait_for(
                until(drone.telemetry.position(), lambda p: p.relative_altitude_m > 1.9), 30
            )
            await asyncio.wait_for(drone.action.land(), 20)
            results["disarmed"] = await asyncio.wait_for(
                until(drone.telemetry.armed(), lambda a: not a), 40
            )
            results["in_air_at_end"] = await asyncio.wait_for(
                until(drone.telemetry.in_air(), lambda _: True), 20
            )
        finally:
            drone._stop_mavsdk_server()

    vehicle = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{port}",)))
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        asyncio.run(asyncio.wait_for(session(), 180))
    finally:
        vehicle.stop()
        thread.join(5)
    assert results["in_air_at_start"] is False
    assert results["climbed"].relative_altitude_m > 1.9
    assert results["disarmed"] is False
    assert results["in_air_at_end"] is False
