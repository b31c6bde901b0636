"""How a flight ends when it does not end as planned, and how it starts on a disarmed vehicle
or a refusing one:
``quadpayload fly`` against ``quadpayload sim``, two processes over loopback UDP, with a
ground-station link on the vehicle (its own port) to act and to watch as a GCS would.

- a ground station switching the vehicle to Hold mid-mission: the bridge stops ("vehicle left
  OFFBOARD") and sends no more motor commands;
- the tilt limit (``--max-tilt``) in flight, with ``--end land``: hand-back to Land;
- a vehicle spawned landed and disarmed: the bridge arms it after OFFBOARD.
- a vehicle that refuses OFFBOARD (flight termination active): three requests, a pre-stream
  before each retry, then the vehicle's answer.

Every flight is on the truth state (``--state-source truth``, the vehicle's ``--truth``) of
an ideal lockstep vehicle (``--realism ideal --lockstep``: a loaded machine delays the
loop, not the vehicle's clock), so the estimator's state of the art is not what they
test; all judge order and the vehicle's clock, no wall-clock threshold.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from pymavlink import mavutil

from quadpayload.bridge.flight.connection import (
    MODES,
    mode_of,
    open_link,
    project_dialect,
    wait_heartbeat,
)
from quadpayload.bridge.flight.internals_log import read_events, read_internals
from quadpayload.sim.plant.state import PHI, THETA
from tests.bridge_harness import free_udp_port, start_fly, vehicle

BOUND_S = 180.0  # bounds a broken run; no speed goal
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
COMMON = ("--state-source", "truth", "--no-resynthesis")


def _events(log_dir, name=None):
    path = log_dir / "events.jsonl"
    if not path.exists():
        return []
    return [e for e in read_events(path) if name is None or e["event"] == name]


def _wait_event(bridge, log_dir, name: str) -> dict:
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        got = _events(log_dir, name)
        if got:
            return got[0]
        if bridge.poll() is not None:
            raise AssertionError(f"the bridge ended before {name!r}: {bridge.stderr.read()}")
        time.sleep(0.05)  # polls the log; not a readiness wait on time
    raise AssertionError(f"no {name!r} event")


def _tlog(path):
    """Every message of a .tlog, in order (pymavlink's reader, the project dialect)."""
    log = mavutil.mavlink_connection(str(path), dialect=project_dialect())
    out = []
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            out.append(m)
    return out


def _vehicle_heartbeats(msgs):
    return [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
            and m.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID]  # fmt: skip


def _finish(bridge) -> str:
    try:
        return bridge.communicate(timeout=BOUND_S)[1]
    finally:
        if bridge.poll() is None:
            bridge.kill()
            bridge.communicate(timeout=10)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One gains cache for the module's flights: the default design is made once."""
    return tmp_path_factory.mktemp("gains")


@pytest.fixture
def rig(tmp_path):
    """(vehicle port, ground-station link, log dir, sim log path)."""
    port, gcs_port = free_udp_port(), free_udp_port()
    gcs = open_link(f"udpin:127.0.0.1:{gcs_port}", source_system=250, source_component=190)
    try:
        yield port, gcs_port, gcs, tmp_path / "log"
    finally:
        gcs.close()


def _gcs_mode(gcs, timeout_s: float = 30.0):
    """(mode (main, sub), armed) of the vehicle's next heartbeat on the ground station's link
    after what has queued up there (so: its mode now)."""
    while gcs.recv_match(blocking=False) is not None:
        pass
    hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
    assert hb is not None
    return mode_of(hb), bool(hb.base_mode & ARMED)


@pytest.mark.slow  # ~12 s: one flight
def test_a_ground_station_taking_over_mid_mission_stops_the_bridge(rig, cache, tmp_path):
    port, gcs_port, gcs, log_dir = rig
    with vehicle(
        [port, gcs_port], "--realism", "ideal", "--lockstep", log_path=tmp_path / "sim.log"
    ):
        bridge = start_fly(port, log_dir, cache, *COMMON)
        try:
            _wait_event(bridge, log_dir, "engaged")
            wait_heartbeat(gcs, 30)  # the GCS answers the address it heard the vehicle from
            main, sub = MODES["hold"]
            # the GCS's DO_SET_MODE Hold (custom mode), as QGroundControl's mode menu sends it
            gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                      main, sub, 0, 0, 0, 0)  # fmt: skip
        finally:
            err = _finish(bridge)
        # the vehicle stays in Hold: the bridge did not take it back
        assert _gcs_mode(gcs)[0] == MODES["hold"]
    assert bridge.returncode == 1, err
    (end,) = _events(log_dir, "end")
    assert end["reason"] == "vehicle left OFFBOARD"
    assert "the vehicle left OFFBOARD (now HOLD)" in err
    # after the first Hold heartbeat the bridge read, at most the command already under way
    msgs = _tlog(log_dir / "flight.tlog")
    offboard_at = next(i for i, m in enumerate(msgs) if m.get_type() == "COMMAND_ACK"
                       and m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE)  # fmt: skip
    hold_at = next(i for i, m in enumerate(msgs) if i > offboard_at and m.get_type() == "HEARTBEAT"
                   and m in _vehicle_heartbeats([m]) and mode_of(m) == MODES["hold"])  # fmt: skip
    after = [m for m in msgs[hold_at:] if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
    before = [m for m in msgs[:hold_at] if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
    assert len(before) > 100 and len(after) <= 1


@pytest.mark.slow  # ~12 s: one flight
def test_the_tilt_limit_hands_back_and_end_land_lands(rig, cache, tmp_path):
    port, gcs_port, gcs, log_dir = rig
    limit_deg = 2.0  # the 1 m step tilts the quad more than that
    with vehicle(
        [port, gcs_port], "--realism", "ideal", "--lockstep", log_path=tmp_path / "sim.log"
    ):
        bridge = start_fly(port, log_dir, cache, *COMMON,
                           "--max-tilt", str(limit_deg), "--end", "land")  # fmt: skip
        err = _finish(bridge)
        assert _gcs_mode(gcs)[0] == MODES["land"]
    assert bridge.returncode == 1, err
    (end,) = _events(log_dir, "end")
    assert end["reason"] == "safety limit" and end["end_action"] == "land"
    assert end["handed_back"] and "vehicle switched to LAND" in err
    told = float(err.split("tilt ")[1].split(" deg")[0])
    assert told >= limit_deg and f"beyond the {limit_deg:.0f} deg limit" in err  # rounded
    # every control step flown was inside the limit: the stop came at the first outside it
    d = read_internals(log_dir / "internals.csv")
    assert len(d["t_s"]) > 10
    tilt = np.degrees(np.arccos(np.cos(d["x"][:, PHI]) * np.cos(d["x"][:, THETA])))
    assert tilt.max() <= limit_deg
    assert tilt[-1] > 0.5 * limit_deg  # it was on its way out, not stopped at hover


@pytest.mark.slow  # ~12 s: one flight
def test_the_bridge_arms_a_vehicle_spawned_landed_and_disarmed(rig, cache, tmp_path):
    port, gcs_port, gcs, log_dir = rig
    # the harness spawns hovering; a later --spawn wins
    with vehicle([port, gcs_port], "--realism", "ideal", "--lockstep", "--spawn", "landed",
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        assert _gcs_mode(gcs)[1] is False, "the vehicle must start disarmed"
        bridge = start_fly(port, log_dir, cache, *COMMON)
        try:
            _wait_event(bridge, log_dir, "armed")
            # as a ground station sees it: armed, in OFFBOARD
            assert _gcs_mode(gcs) == (MODES["offboard"], True)
            bridge.send_signal(signal.SIGINT)
        finally:
            err = _finish(bridge)
    names = [e["event"] for e in _events(log_dir)]
    assert names.index("prestream_done") < names.index("mode") < names.index("armed"), names
    (mode,) = _events(log_dir, "mode")
    assert mode["mode"] == "offboard"
    # the vehicle's side, in the bridge's log: OFFBOARD accepted, then the arm command
    # accepted, and the vehicle saying so
    msgs = _tlog(log_dir / "flight.tlog")
    acks = [(i, m.command, m.result) for i, m in enumerate(msgs) if m.get_type() == "COMMAND_ACK"]
    mode_ack = next(a for a in acks if a[1] == mavutil.mavlink.MAV_CMD_DO_SET_MODE)
    arm_ack = next(a for a in acks if a[1] == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert mode_ack[2] == arm_ack[2] == mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert mode_ack[0] < arm_ack[0]
    texts = [m.text for m in msgs[mode_ack[0] :] if m.get_type() == "STATUSTEXT"]
    assert "Armed by external command" in texts, texts
    assert "Traceback" not in err


@pytest.mark.slow  # ~15 s: three OFFBOARD requests, a pre-stream before each
def test_an_offboard_refusal_is_retried_after_another_pre_stream_then_given_up(
    rig, cache, tmp_path
):
    """A vehicle whose flight termination is active denies every mode change: the bridge
    asks three times, streaming hover for a pre-stream period (1.2 s of vehicle time) before
    each new request, then gives up with the vehicle's answer."""
    port, gcs_port, gcs, log_dir = rig
    with vehicle([port, gcs_port], "--realism", "ideal", "--lockstep",
                 log_path=tmp_path / "sim.log"):  # fmt: skip
        wait_heartbeat(gcs, 30)
        # ready first: a booting vehicle (MAV_STATE_BOOT) refuses commands for now
        ready = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=BOUND_S,
                               condition="HEARTBEAT.system_status != 1")  # fmt: skip
        assert ready is not None
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 0,
                                  1, 0, 0, 0, 0, 0, 0)  # fmt: skip
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=30)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        bridge = start_fly(port, log_dir, cache, *COMMON)
        err = _finish(bridge)
    assert bridge.returncode != 0 and "Traceback" not in err, err
    refused = _events(log_dir, "mode_refused")
    assert [e["attempt"] for e in refused] == [1, 2]
    assert all(e["mode"] == "offboard" for e in refused)
    assert not _events(log_dir, "engaged")
    # the three DENIED answers, each after 1.2 s more of hover on the vehicle's clock
    msgs = _tlog(log_dir / "flight.tlog")
    t_us, at = None, []
    for m in msgs:
        if m.get_type() == "PAYLOAD_STATE":
            t_us = m.time_usec
        elif m.get_type() == "COMMAND_ACK" and m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
            at.append((t_us, m.result))
    # (the fourth: the hand-back to Hold the bridge tries at its end, denied as well)
    assert [r for _, r in at] == [mavutil.mavlink.MAV_RESULT_DENIED] * 4
    gaps_s = np.diff([t for t, _ in at[:3]]) * 1e-6
    assert np.all(gaps_s >= 1.2), gaps_s
    assert "vehicle refused mode OFFBOARD (MAV_RESULT 2)" in err, err
