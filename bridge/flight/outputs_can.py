"""Motor commands to the ESCs over CAN: DroneCAN ``esc.RawCommand`` through python-can.

The companion side of the CAN motor path (the vehicle side is
:mod:`quadpayload.sim.vehicle.can_esc`, the wire format :mod:`quadpayload.sim.wire.dronecan`).
It plays the flight controller's role on the bus: it broadcasts one
RawCommand per control step (``cmd = round(u * 8191)``, index n = PX4 motor n + 1), a
NodeStatus every second, and reads back the ESCs' esc.Status rotor speeds.

Motor order: :meth:`CanMotorOutput.send` takes PX4 motor order. Given the airframe, the
number of motors is its ``CA_ROTOR_COUNT`` and :meth:`CanMotorOutput.send_model_order` maps
the plant model's rotor order to PX4 motors through the ``CA_ROTOR{n}_PX/PY`` geometry
(:attr:`quadpayload.firmware_params.Airframe.model_order`), so another airframe needs only another
``.params`` file.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from quadpayload.bridge.flight.outputs import MotorCommandError
from quadpayload.firmware_params import Airframe
from quadpayload.sim.wire.dronecan import (
    ESC_STATUS,
    PRIORITY_COMMAND,
    RAW_COMMAND,
    CanBusConfigError,
    MalformedTransferError,
    MotorCommandRefusedError,
    command_to_raw,
    decode_esc_status,
    encode_raw_command,
)
from quadpayload.sim.wire.dronecan_node import DroneCanNode, check_node_id

__all__ = ["CanMotorCommandError", "CanMotorOutput"]


class CanMotorCommandError(MotorCommandError, MotorCommandRefusedError):
    """A refused motor command: both the bridge's sink error and the CAN path's refusal."""


class CanMotorOutput(DroneCanNode):
    """Motor-command sink on a CAN bus (DroneCAN esc.RawCommand).

    Parameters
    ----------
    interface, channel
        python-can interface and channel, e.g. ``"virtual", "qp0"`` or ``"socketcan", "can0"``.
    node_id
        This node's id, 1..127 (PX4's flight controller defaults to 1).
    airframe
        If given, the motor count and the model-to-PX4 rotor order come from its CA_ROTOR
        parameters.
    n_motors
        Motor count when no airframe is given (default 4).
    esc_node_id
        If given, only esc.Status from this node is read; others are counted in ``ignored``.
    kwargs
        See :class:`quadpayload.sim.wire.dronecan_node.DroneCanNode` (``bus``, ``rx_budget_s``,
        python-can options).

    Examples
    --------
    >>> out = CanMotorOutput("virtual", "doctest-out", node_id=1)
    >>> out.send([0.7, 0.7, 0.7, 0.7])
    True
    >>> out.status() is None
    True
    >>> out.close()
    """

    def __init__(
        self,
        interface: str = "virtual",
        channel: Any = "qp0",
        node_id: int = 1,
        *,
        airframe: Airframe | None = None,
        n_motors: int | None = None,
        esc_node_id: int | None = None,
        **kwargs: Any,
    ) -> None:
        self.airframe = airframe
        if airframe is not None and n_motors not in (None, len(airframe.rotors)):
            raise CanBusConfigError(
                f"n_motors={n_motors} contradicts the airframe's CA_ROTOR_COUNT "
                f"{len(airframe.rotors)}; leave n_motors out"
            )
        self.n_motors = len(airframe.rotors) if airframe is not None else (n_motors or 4)
        if not 1 <= self.n_motors <= 20:
            raise CanBusConfigError(f"RawCommand drives 1..20 motors, got {self.n_motors}")
        self.esc_node_id = (
            None if esc_node_id is None else check_node_id(esc_node_id, "esc_node_id")
        )
        super().__init__(interface, channel, node_id, (ESC_STATUS,), **kwargs)
        self.commands_sent = 0
        self._omega = np.full(self.n_motors, math.nan)
        self._status_seen = np.zeros(self.n_motors, dtype=bool)
        self.last_status_s: float | None = None

    def send(self, u_px4_order: Any) -> bool:
        """Broadcast one normalized motor command, PX4 motor order, values in [0, 1].

        Returns
        -------
        bool
            True when every frame went onto the bus; False if python-can could not send
            (counted in ``tx_errors``; the next command simply follows).

        Raises
        ------
        CanMotorCommandError
            (a :class:`quadpayload.bridge.flight.outputs.MotorCommandError`, as every sink raises,
            and a :class:`quadpayload.sim.wire.dronecan.MotorCommandRefusedError`) if the vector has
            the wrong length or any value is non-finite or outside [0, 1]; nothing is sent then.
        """
        self._check_open()
        try:
            raw = command_to_raw(u_px4_order, self.n_motors)
        except MotorCommandRefusedError as exc:
            raise CanMotorCommandError(str(exc)) from None
        ok = self.broadcast(RAW_COMMAND, encode_raw_command(raw), PRIORITY_COMMAND)
        if ok:
            self.commands_sent += 1
        self._drain()  # keeps the receive queue short even if status() is never called
        return ok

    def send_model_order(self, u_model_order: Any) -> bool:
        """Like :meth:`send`, in the plant model's rotor order (needs the airframe)."""
        order = self._model_order()
        try:
            u = np.asarray(u_model_order, dtype=float)
        except (TypeError, ValueError):
            u = None
        if u is None or u.shape != (self.n_motors,):
            raise CanMotorCommandError(
                f"motor command must have {self.n_motors} values (one per rotor), got {u!r}"
            )
        u_px4 = np.empty(self.n_motors)
        u_px4[list(order)] = u
        return self.send(u_px4)

    def status(self) -> np.ndarray | None:
        """Latest rotor speeds reported by the ESCs, rad/s, PX4 motor order.

        None until every motor's ESC has reported at least once.
        """
        self._check_open()
        self._drain()
        if not self._status_seen.all():
            return None
        return self._omega.copy()

    def status_model_order(self) -> np.ndarray | None:
        """Like :meth:`status`, in the plant model's rotor order (needs the airframe)."""
        omega = self.status()
        return None if omega is None else omega[list(self._model_order())]

    def _model_order(self) -> tuple[int, ...]:
        if self.airframe is None:
            raise CanBusConfigError(
                "model rotor order needs the airframe: CanMotorOutput(..., airframe=...)"
            )
        return self.airframe.model_order

    def _drain(self) -> None:
        for cid, payload in self._receive():
            if self.esc_node_id is not None and cid.source_node_id != self.esc_node_id:
                self.ignored += 1
                continue
            try:
                status = decode_esc_status(payload)
            except MalformedTransferError as exc:
                self._refuse(exc.reason, str(exc))
                continue
            if status.esc_index >= self.n_motors:
                self.ignored += 1  # an ESC this airframe does not use
                continue
            self._omega[status.esc_index] = status.omega_rad_s
            self._status_seen[status.esc_index] = True
            self.last_status_s = time.monotonic()
