"""``--cpu LIST``: pin a process to CPUs (shared by ``sim`` and ``fly``).

Lockstep vehicle and companion take turns: one waits while the other computes. On the same
core the hand-over is a plain context switch; on two cores the waiting core idles, and on a
virtual machine waking an idle vCPU goes through the hypervisor (measured here: about 100 us
each way, more than the vehicle's own work per step). See docs/vehicle.md, "Lockstep".
"""

from __future__ import annotations

import argparse
import os

from quadpayload.firmware_params import QuadPayloadError


def add_cpu_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--cpu",
        metavar="LIST",
        help="pin the process to these CPUs, e.g. 1 or 0,2-3 (lockstep: give vehicle and "
        "companion the same one)",
    )


def parse_cpu_list(text: str) -> tuple[int, ...]:
    """``"0,2-3"`` -> ``(0, 2, 3)``; a clear error for anything else.

    Raises
    ------
    QuadPayloadError
        For an empty list, a bad item or a range that runs backwards.
    """
    cpus: set[int] = set()
    for item in text.split(","):
        item = item.strip()
        lo, sep, hi = item.partition("-")
        try:
            first = int(lo)
            last = int(hi) if sep else first
        except ValueError:
            msg = f"--cpu {text!r}: {item!r} is not a CPU number or range"
            raise QuadPayloadError(msg) from None
        if first < 0 or last < first:
            raise QuadPayloadError(f"--cpu {text!r}: {item!r} is not a valid range")
        cpus.update(range(first, last + 1))
    return tuple(sorted(cpus))


def pin_to_cpus(text: str) -> tuple[int, ...]:
    """Pin the calling process to the CPUs of ``text`` (see :func:`parse_cpu_list`).

    Raises
    ------
    QuadPayloadError
        If a CPU is not available to this process, or the OS refuses.
    """
    cpus = parse_cpu_list(text)
    try:
        allowed = os.sched_getaffinity(0)
    except AttributeError:  # not Linux
        raise QuadPayloadError("--cpu needs an OS with sched_setaffinity (Linux)") from None
    missing = sorted(set(cpus) - allowed)
    if missing:
        offered = ",".join(str(c) for c in sorted(allowed))
        raise QuadPayloadError(
            f"--cpu {text}: CPU {missing[0]} is not available here (this process may use {offered})"
        )
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as exc:
        raise QuadPayloadError(f"--cpu {text}: {exc.strerror or exc}") from None
    return cpus
