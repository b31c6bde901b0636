"""Connecting to a vehicle: heartbeat, parameters, airframe, clock sync and the tlog."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadpayload.bridge.flight import connection as link
from quadpayload.bridge.flight.config import (
    TLOG_FILE,
    UNUSED_STREAMS,
)
from quadpayload.firmware_params import Airframe
from quadpayload.sim.wire.tlog import TlogWriter

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------ connect
@dataclass
class Session:
    """An open link to a vehicle, with its parameters and airframe."""

    conn: Any
    params: link.VehicleParams
    airframe: Airframe
    heartbeat: Any
    timesync: link.TimesyncEstimate | None
    tlog: TlogWriter | None


def connect(
    url: str,
    rate_hz: float,
    heartbeat_timeout_s: float = 10.0,
    log_dir: str | Path | None = None,
    signing_key: bytes | None = None,
    say: Callable[[str], None] | None = None,
    check_heartbeat: Callable[[Any], None] | None = None,
    local_params: Any = None,
    state_source: str = "truth",
) -> Session:
    """Open the link, wait for the heartbeat, fetch parameters, set stream rates, TIMESYNC.

    ``check_heartbeat(hb)`` may refuse the vehicle (raise) before anything else is asked of
    it, e.g. an autopilot the chosen output does not support.

    ``state_source`` ``estimate`` asks for the streams the estimator fuses (ATTITUDE at the
    control rate, LOCAL_POSITION_NED, HIGHRES_IMU and ESC_STATUS) instead of PAYLOAD_STATE.

    Raises
    ------
    LinkError
        No heartbeat, incomplete parameters.
    ParamFileError
        The vehicle's parameters do not describe a valid airframe (names the parameter).
    """
    say = say or log.info
    conn = link.open_link(url)
    tlog = None
    if log_dir is not None:
        tlog = TlogWriter(Path(log_dir) / TLOG_FILE)
        tlog.attach(conn)
    if signing_key is not None:
        from quadpayload.bridge.flight.outputs import setup_signing

        setup_signing(conn, signing_key)
    say(f"waiting for a vehicle heartbeat on {url} ...")
    hb = link.wait_heartbeat(conn, heartbeat_timeout_s)
    if check_heartbeat is not None:
        try:
            check_heartbeat(hb)
        except BaseException:
            conn.close()
            raise
    if hb.system_status == link.MAV_STATE_BOOT:
        say("the vehicle is starting (MAV_STATE_BOOT; the simulated one compiles its physics "
            "on a first run): waiting until it is ready ...")  # fmt: skip
        hb = link.wait_ready(conn, hb)
    say(f"vehicle {conn.target_system}/{conn.target_component}: mode "
        f"{link.mode_name(hb).upper()}; fetching parameters ...")  # fmt: skip
    params = link.fetch_params(conn)
    if local_params is not None:
        # --airframe FILE: what a stock PX4 does not serve (QP_*) comes from the file.
        params = dataclasses.replace(params, local=local_params)
    airframe = params.airframe()
    say(f"{len(params.values)} parameters; airframe hash {airframe.params_hash()[:16]}")
    from quadpayload.sim.wire.dialect import mavlink as dialect

    streams = [("ATTITUDE", rate_hz), ("PAYLOAD_STATE", rate_hz),
               ("LOCAL_POSITION_NED", min(rate_hz, 50.0))]  # fmt: skip
    unused = UNUSED_STREAMS
    if state_source == "estimate":
        streams = [
            ("ATTITUDE", rate_hz),
            ("LOCAL_POSITION_NED", min(rate_hz, 50.0)),
            ("HIGHRES_IMU", min(rate_hz, 50.0)),
            ("ESC_STATUS", min(rate_hz, 100.0)),
        ]
        unused = tuple(n for n in UNUSED_STREAMS if n != "HIGHRES_IMU")  # fmt: skip
    for name, hz in streams:
        msg_id = getattr(dialect, f"MAVLINK_MSG_ID_{name}", None)
        if msg_id is not None:
            link.set_message_interval(conn, msg_id, hz)
    # Streams the loop does not use cost it parsing time (about 40 % of the packets at PX4's
    # onboard rates); rates are per link, so a ground station's link keeps them.
    for name in unused:
        msg_id = getattr(dialect, f"MAVLINK_MSG_ID_{name}", None)
        if msg_id is not None:
            link.set_message_interval(conn, msg_id, 0.0)
    try:
        ts = link.estimate_timesync(conn, n=5)
        say(f"link round trip {ts.rtt_s * 1e3:.2f} ms (median {ts.rtt_median_s * 1e3:.2f} ms), "
            f"clock offset {ts.offset_s * 1e3:+.1f} ms")  # fmt: skip
    except link.LinkError as exc:
        log.warning("%s", exc)
        ts = None
    return Session(conn, params, airframe, hb, ts, tlog)
