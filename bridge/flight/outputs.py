"""Motor-command sinks: where the law's rotor speeds go, in PX4 motor order, normalized.

Every sink takes ``u_px4``: one value in [0, 1] per PX4 motor (``omega = u * QP_OMEGA_MAX``).
A command with any non-finite or out-of-range value is refused whole, before anything is sent
(the vehicle does the same on its side). The model's rotor order is mapped to PX4 motors by
the airframe's :attr:`~quadpayload.firmware_params.Airframe.model_order`, derived from the CA_ROTOR
parameters, never hard-coded.

Sinks here: :class:`MavlinkMotorOutput` (SET_ACTUATOR_CONTROL_TARGET, optionally MAVLink 2
signed). The CAN sink (``quadpayload.bridge.flight.outputs_can.CanMotorOutput``, DroneCAN
esc.RawCommand) has the same ``send``/``close`` interface, :class:`MotorOutput`.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from quadpayload.firmware_params import Airframe, QuadPayloadError

log = logging.getLogger(__name__)

#: SET_ACTUATOR_CONTROL_TARGET carries 8 controls; the quad uses the first 4.
N_CONTROLS = 8


class MotorCommandError(QuadPayloadError, ValueError):
    """A motor command was refused (wrong length, non-finite or outside [0, 1])."""


class SigningKeyError(QuadPayloadError, ValueError):
    """A MAVLink 2 signing key could not be read."""


@runtime_checkable
class MotorOutput(Protocol):
    """A motor-command sink.

    ``send(u_px4)`` sends one command (a value in [0, 1] per PX4 motor) or raises
    :class:`MotorCommandError` without sending anything; ``close()`` releases the link.
    """

    def send(self, u_px4: Sequence[float]) -> None: ...

    def close(self) -> None: ...


def check_command(u_px4: Sequence[float], n_motors: int = 4) -> np.ndarray:
    """Validate a normalized PX4-order command; return it as a float array.

    Raises
    ------
    MotorCommandError
        If it does not have ``n_motors`` entries, or any is non-finite or outside [0, 1].
    """
    u = np.asarray(u_px4, dtype=float)
    if u.shape != (n_motors,):
        raise MotorCommandError(f"motor command needs {n_motors} values, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise MotorCommandError(f"motor command {u.tolist()} has a non-finite value; refused")
    if np.any(u < 0.0) or np.any(u > 1.0):
        raise MotorCommandError(f"motor command {u.tolist()} is outside [0, 1]; refused")
    return u


def px4_command_from_model(omega_model_rad_s: Sequence[float], airframe: Airframe) -> np.ndarray:
    """Rotor speeds in model order (rad/s) -> normalized command in PX4 motor order.

    Saturates to [0, 1] (the law saturates already; this is the last guard against rounding),
    but a non-finite speed is an error, never clipped.
    """
    omega = np.asarray(omega_model_rad_s, dtype=float)
    if omega.shape != (4,) or not np.all(np.isfinite(omega)):
        raise MotorCommandError(f"rotor speeds {omega.tolist()} are not 4 finite values")
    u = np.empty(4)
    u[list(airframe.model_order)] = omega / airframe.omega_max_rad_s
    return np.clip(u, 0.0, 1.0)


def model_speeds_from_px4(u_px4: Sequence[float], airframe: Airframe) -> np.ndarray:
    """Inverse of :func:`px4_command_from_model`: PX4-order command -> model-order rad/s."""
    u = np.asarray(u_px4, dtype=float)
    return u[list(airframe.model_order)] * airframe.omega_max_rad_s


def signing_key(text: str) -> bytes:
    """A 32-byte MAVLink 2 signing key from 64 hex digits, or from a passphrase.

    A passphrase is hashed with SHA-256, as MAVProxy's ``signing setup`` and QGroundControl
    do, so the same passphrase gives the same key on every side.
    """
    text = text.strip()
    if not text:
        raise SigningKeyError("empty signing key: give 64 hex digits or a passphrase")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode()).digest()


def load_signing_key_file(path: str | Path) -> bytes:
    """A signing key from a file: 32 raw bytes, 64 hex digits, or a passphrase (SHA-256).

    The very rules (and loader) of the simulated vehicle's ``--signing-key``, so both sides
    read a key file alike; a file readable by group or others is refused (``chmod 600``).
    """
    from quadpayload.sim.wire.signing import LinkError, load_signing_key

    try:
        return load_signing_key(path)
    except LinkError as exc:
        raise SigningKeyError(str(exc)) from None


def setup_signing(connection: Any, key: bytes, *, link_id: int = 0) -> None:
    """Sign every packet ``connection`` sends from now on (pymavlink's own signing).

    Incoming unsigned packets are still accepted: the vehicle's telemetry need not be signed
    for the vehicle to refuse unsigned commands.
    """
    if len(key) != 32:
        raise SigningKeyError(f"a MAVLink 2 signing key has 32 bytes, got {len(key)}")
    connection.setup_signing(
        key, sign_outgoing=True, allow_unsigned_callback=lambda _mav, _msgid: True,
        link_id=link_id,
    )  # fmt: skip


class MavlinkMotorOutput:
    """Motor commands as SET_ACTUATOR_CONTROL_TARGET (group 0, controls[0..3] = PX4 motors).

    Parameters
    ----------
    connection
        A pymavlink connection (``mavutil.mavlink_connection``); signing, if wanted, is set
        up on it (:func:`setup_signing`).
    target_system, target_component
        The flight controller's ids.
    clock_us
        Source of the message's ``time_usec``; by default microseconds since start.
    """

    def __init__(
        self,
        connection: Any,
        target_system: int = 1,
        target_component: int = 1,
        clock_us: Any = None,
    ) -> None:
        self.connection = connection
        self.target_system = target_system
        self.target_component = target_component
        t0 = time.monotonic()
        self._clock_us = clock_us or (lambda: int((time.monotonic() - t0) * 1e6))
        self.sent = 0

    def send(self, u_px4: Sequence[float]) -> None:
        u = check_command(u_px4)
        controls = [float(v) for v in u] + [0.0] * (N_CONTROLS - len(u))
        self.connection.mav.set_actuator_control_target_send(
            int(self._clock_us()), 0, self.target_system, self.target_component, controls
        )
        self.sent += 1

    def close(self) -> None:
        """Nothing to release: the connection belongs to the caller."""
