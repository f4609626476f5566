"""The runner's output rings: preallocated numpy rings of signal rows with a monotonically increasing write
counter (one writer; readers copy, then check they were not overrun)."""

from __future__ import annotations

import numpy as np

from ..signals import NAMES

_NAN = float("nan")


class SignalRing:
    """Preallocated ring of signal rows. One writer; readers copy and then check they were not overrun.

    ``buf`` and ``counter`` may live in shared memory (``process_runner``): the writer and its readers can then
    be in different processes."""

    def __init__(
        self, capacity: int, width: int = len(NAMES), buf: np.ndarray | None = None, counter: np.ndarray | None = None
    ):
        self.capacity = capacity
        self.buf = np.zeros((capacity, width)) if buf is None else buf
        self._counter = np.zeros(1, dtype=np.int64) if counter is None else counter

    @property
    def count(self) -> int:
        """Rows ever written; row r lives at buf[r % capacity]."""
        return int(self._counter[0])

    def write(self, rows: list) -> None:
        n = len(rows)
        if n == 0:
            return
        i = self.count % self.capacity
        if i + n <= self.capacity:
            self.buf[i : i + n] = rows
        else:
            cut = self.capacity - i
            self.buf[i:] = rows[:cut]
            self.buf[: n - cut] = rows[cut:]
        self._counter[0] += n  # publish after the data is in place

    def write_slots(self, n: int, parts: list[tuple[int, np.ndarray]]) -> None:
        """Write n rows, NaN but for ``parts``: (first column, rows (m <= n, width)) each, from the first row."""
        i = self.count % self.capacity

        def at(m: int):
            return slice(i, i + m) if i + m <= self.capacity else (i + np.arange(m)) % self.capacity

        self.buf[at(n)] = _NAN
        for o, rows in parts:
            if rows.shape[0]:
                self.buf[at(rows.shape[0]), o : o + rows.shape[1]] = rows
        self._counter[0] += n

    def fill(self, n: int, value: float = _NAN) -> None:
        """Write n rows of one value (cheaper than building them)."""
        i = self.count % self.capacity
        if i + n <= self.capacity:
            self.buf[i : i + n] = value
        else:
            self.buf[i:] = value
            self.buf[: n - (self.capacity - i)] = value
        self._counter[0] += n

    def read(self, start: int, end: int | None = None, step: int = 1) -> tuple[np.ndarray, int]:
        """Copy of rows [start, end) (end defaults to the current count), clipped to what is still held;
        with ``step`` > 1 every step-th row, the newest always included.

        Returns (rows, index of the first returned row)."""
        end = self.count if end is None else min(end, self.count)
        start = max(start, end - self.capacity, 0)
        rows = np.arange(end - 1, start - 1, -step)[::-1]
        out = self.buf[rows % self.capacity]
        # Rows overwritten while copying belong to the next lap: drop them.
        keep = rows >= self.count - self.capacity
        if not keep.all():
            out, rows = out[keep], rows[keep]
        return out, int(rows[0]) if rows.size else end


def read_with_ghosts(ring: SignalRing, gring: SignalRing, start: int, end: int | None = None):
    """Rows [start, end) of the main ring and the ghost ring's rows of the same steps: (rows, ghost rows, index
    of the first row); ghost rows None if the ghost ring lapped between the two reads."""
    rows, first = ring.read(start, end)
    g, gfirst = gring.read(first, first + rows.shape[0])
    return rows, (g if gfirst == first and g.shape[0] == rows.shape[0] else None), first
