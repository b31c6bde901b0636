"""The logs' one CSV format: a header of known columns, one row of numbers per step, flushed
at least every ``flush_interval_s`` (a crash loses at most that much), and a reader that drops
a last row cut short by a crash and names the file and line of anything else wrong.

``internals.csv`` (:mod:`.internals_log`) and ``estimator.csv`` (:mod:`.estimator_log`) are
written and read through it.
"""

from __future__ import annotations

import csv
import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


class CsvLog:
    """Writes one CSV file: the header at once, then :meth:`write_row` per step.

    Parameters
    ----------
    path
        The file to create (its folder is made if missing).
    columns
        The header.
    flush_interval_s
        Rows reach the file at most this late, s.
    clock
        Monotonic clock for the flush interval (injectable).
    """

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str],
        flush_interval_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", newline="")  # noqa: SIM115 - closed in close()
        self._csv = csv.writer(self._file)
        self._csv.writerow(columns)
        self._flush_interval_s = flush_interval_s
        self._clock = clock
        self._last_flush = clock()
        self.rows = 0

    def write_row(self, cells: Sequence[str]) -> None:
        """Append one row of already formatted cells."""
        self._csv.writerow(cells)
        self.rows += 1
        now = self._clock()
        if now - self._last_flush >= self._flush_interval_s:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_csv_log(
    path: str | Path,
    columns: Sequence[str],
    error: type[Exception],
    what: str,
    empty: str,
) -> np.ndarray:
    """The rows of a log written by :class:`CsvLog`, as an (n, len(columns)) array.

    ``what`` names the kind of log in messages ("an internals log"), ``empty`` is the message
    for a log without rows. A last row cut short (the writer stopped mid-row) is dropped with
    a warning.

    Raises
    ------
    error
        Missing or unreadable file, another header, a short row before the last, a cell that
        is not a number, or no rows.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise error(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not {what} (not UTF-8 text)") from None
    columns = tuple(columns)
    if not lines or tuple(lines[0].split(",")) != columns:
        raise error(f"{path}: not {what} (unexpected header)")
    rows = []
    for lineno, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        if len(cells) != len(columns):
            if lineno == len(lines):
                log.warning("%s: last row incomplete (the writer stopped mid-row); dropped", path)
                break
            raise error(f"{path}:{lineno}: {len(cells)} columns, expected {len(columns)}")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            raise error(f"{path}:{lineno}: a value is not a number") from None
    if not rows:
        raise error(f"{path}: {empty}")
    return np.array(rows)
