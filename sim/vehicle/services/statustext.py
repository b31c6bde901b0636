"""STATUSTEXT: the vehicle's events as MAVLink text, chunked as MAVLink 2 does."""

from __future__ import annotations

from quadpayload.sim.wire.dialect import mavlink as mav


def statustext_messages(severity: int, text: str, text_id: int) -> list[mav.MAVLink_message]:
    """STATUSTEXT for ``text``: one message up to 50 characters, else 50-character chunks
    sharing ``text_id`` (MAVLink 2 chunking; the last chunk is NUL-terminated)."""
    raw = text.encode("ascii", errors="replace")
    if len(raw) <= 50:
        return [mav.MAVLink_statustext_message(severity, raw)]
    chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
    if len(chunks[-1]) == 50:
        chunks.append(b"")
    return [
        mav.MAVLink_statustext_message(severity, c, text_id, seq) for seq, c in enumerate(chunks)
    ]
