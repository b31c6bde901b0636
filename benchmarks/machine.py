"""What the benchmarks report about the machine they ran on (it is shared and virtual)."""

from __future__ import annotations


def cpu_steal_jiffies() -> tuple[int, int]:
    """(steal, total) jiffies from /proc/stat: time the hypervisor gave our vCPUs to others."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields)
