"""The simulated vehicle's ESCs on a CAN bus: DroneCAN RawCommand in, esc.Status out.

The vehicle can take its motor commands from a CAN bus, as a DroneCAN node that plays the
four ESCs: it receives ``uavcan.equipment.esc.RawCommand`` and publishes one
``uavcan.equipment.esc.Status`` per ESC with the rotor speed, plus the NodeStatus heartbeat.
Wire format: :mod:`quadpayload.sim.wire.dronecan`; node: :mod:`quadpayload.sim.wire.dronecan_node`.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from quadpayload.sim.wire.dronecan import (
    ESC_STATUS,
    PRIORITY_STATUS,
    RAD_S_PER_RPM,
    RAW_COMMAND,
    RAW_COMMAND_MAX_VALUES,
    CanBusConfigError,
    DroneCanError,
    EscStatus,
    MalformedTransferError,
    MotorCommandRefusedError,
    decode_raw_command,
    encode_esc_status,
    raw_to_command,
)
from quadpayload.sim.wire.dronecan_node import DroneCanNode, check_node_id

logger = logging.getLogger(__name__)


class EscBus(DroneCanNode):
    """The vehicle's ESCs on a CAN bus: RawCommand in, esc.Status out.

    Parameters
    ----------
    interface, channel
        python-can interface and channel, e.g. ``"virtual", "qp0"`` or ``"socketcan", "vcan0"``.
    node_id
        This ESC node's id, 1..127.
    n_escs
        ESCs played by this node (ESC index n = PX4 motor n + 1).
    command_node_id
        If given, only RawCommands from this node are taken; others are refused and counted
        (two controllers on one bus must not take turns at the motors).
    kwargs
        See :class:`DroneCanNode`.

    Examples
    --------
    >>> bus = EscBus("virtual", "doctest-esc", node_id=20)
    >>> bus.poll()
    []
    >>> bus.close()
    """

    def __init__(
        self,
        interface: str = "virtual",
        channel: Any = "qp0",
        node_id: int = 20,
        *,
        n_escs: int = 4,
        command_node_id: int | None = None,
        **kwargs: Any,
    ) -> None:
        if not 1 <= n_escs <= RAW_COMMAND_MAX_VALUES:
            raise CanBusConfigError(f"n_escs must be 1..{RAW_COMMAND_MAX_VALUES}, got {n_escs}")
        self.n_escs = n_escs
        self.command_node_id = (
            None if command_node_id is None else check_node_id(command_node_id, "command_node_id")
        )
        super().__init__(interface, channel, node_id, (RAW_COMMAND,), **kwargs)
        self.commands_received = 0
        self.last_command: np.ndarray | None = None

    def poll(self) -> list[np.ndarray]:
        """Motor commands received since the last call, oldest first (never blocks).

        Each is an ``np.ndarray`` of ``n_escs`` normalized values in [0, 1], PX4 motor order.
        Malformed frames and refused commands are counted in ``errors`` and left out.
        """
        commands = []
        for cid, payload in self._receive():
            if self.command_node_id is not None and cid.source_node_id != self.command_node_id:
                self._refuse("foreign_node", f"RawCommand from node {cid.source_node_id}")
                continue
            try:
                u = raw_to_command(decode_raw_command(payload), self.n_escs)
            except MalformedTransferError as exc:
                self._refuse(exc.reason, str(exc))
                continue
            except MotorCommandRefusedError as exc:
                self._refuse("refused_value", str(exc))
                continue
            commands.append(u)
        if commands:
            self.commands_received += len(commands)
            self.last_command = commands[-1]
        return commands

    def publish_status(
        self,
        omega_rad_s: Any,
        *,
        voltage_v: float = math.nan,
        current_a: Any = None,
        temperature_k: float = math.nan,
    ) -> bool:
        """Publish one esc.Status per ESC (esc_index n = PX4 motor n + 1).

        Parameters
        ----------
        omega_rad_s
            Rotor speeds, rad/s, PX4 motor order; sent as rpm.
        voltage_v, temperature_k
            Supply voltage, V, and temperature, K (NaN: unknown).
        current_a
            Per-ESC current, A, or None (unknown).

        Returns
        -------
        bool
            False if a frame could not be sent (counted in ``tx_errors``).
        """
        self._check_open()
        omega = np.asarray(omega_rad_s, dtype=float)
        if omega.shape != (self.n_escs,) or not np.all(np.isfinite(omega)):
            raise DroneCanError(
                f"publish_status needs {self.n_escs} finite rotor speeds in rad/s, got {omega!r}"
            )
        current = (
            np.full(self.n_escs, math.nan) if current_a is None else np.asarray(current_a, float)
        )
        if current.shape != (self.n_escs,):
            raise DroneCanError(f"current_a needs {self.n_escs} values (A), got {current_a!r}")
        demand = self.last_command if self.last_command is not None else np.zeros(self.n_escs)
        ok = True
        for n in range(self.n_escs):
            status = EscStatus(
                esc_index=n,
                rpm=round(float(omega[n]) / RAD_S_PER_RPM),
                error_count=self.errors,
                voltage_v=voltage_v,
                current_a=float(current[n]),
                temperature_k=temperature_k,
                power_rating_pct=round(100.0 * float(demand[n])),
            )
            ok &= self.broadcast(ESC_STATUS, encode_esc_status(status), PRIORITY_STATUS)
        self._maybe_node_status(time.monotonic())
        return ok
