"""MAVLink 2 signing rules shared by the vehicle and the companion: key files, timestamps,
and pymavlink's codec with the signature checked before the replay check."""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.wire.dialect import mavlink as mav

#: Seconds between 2015-01-01 and the UNIX epoch (MAVLink signing timestamps start there).
SIGNING_EPOCH_S = 1420070400


class LinkError(QuadPayloadError):
    """A link URL is malformed or its socket/device cannot be opened."""


@dataclass
class Signing:
    """MAVLink 2 signing setup for a link: 32-byte key, link id."""

    key: bytes
    link_id: int = 0


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file: 32 raw bytes, 64 hex digits, or a passphrase (SHA-256 of it,
    as MAVProxy's ``signing setup`` does).

    Raises
    ------
    LinkError
        If the file cannot be read, is empty, or is readable or writable by group or others
        (a key others can read is no secret: ``chmod 600 FILE``).
    """
    import hashlib
    import stat

    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)
        data = Path(path).read_bytes()
    except OSError as exc:
        raise LinkError(f"cannot read the signing key {path}: {exc.strerror}") from None
    if mode & 0o077:
        raise LinkError(
            f"signing key file {path} is accessible by group or others (mode {mode:o}); "
            f"run: chmod 600 {path}"
        )
    if len(data) == 32:
        return data
    text = data.strip()
    if not text:
        raise LinkError(f"signing key file {path} is empty; put a passphrase or 32 bytes in it")
    if len(text) == 64:
        with contextlib.suppress(ValueError):
            return bytes.fromhex(text.decode("ascii"))
    return hashlib.sha256(text).digest()


def signing_timestamp_now() -> int:
    """MAVLink signing timestamp for now: 10 us units since 2015-01-01."""
    return int(max(time.time() - SIGNING_EPOCH_S, 0) * 100_000)


class SigningMAVLink(mav.MAVLink):
    """pymavlink's codec, with the signature verified before the replay check.

    pymavlink's ``check_signature`` stores a stream's timestamp before it checks the
    signature, so one forged packet carrying a far-future timestamp would make every later
    packet of the real sender look replayed. Here a packet must carry a valid signature before
    its timestamp counts.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        import hashlib
        import hmac

        signing = self.signing
        if signing.secret_key is None or len(msgbuf) < 13:
            return False
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream_key = (msgbuf[-13], srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream_key)
        if last is not None:
            if timestamp <= last:
                return False  # replayed (or reordered) packet
        elif timestamp + 6000 * 1000 < signing.timestamp:
            return False  # a new stream more than a minute in the past
        signing.stream_timestamps[stream_key] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True
