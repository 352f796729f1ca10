"""Wall-clock timing of named stages, for the ``timings_s`` of plans and the ``time_s`` of viewpoints."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager


class Stopwatch:
    """Seconds per named stage, summed into a dict, and the seconds since the watch was started.

    Parameters
    ----------
    times : dict of str -> float, optional
        Where the laps are added (default a new dict); a caller that already
        holds some timings (a pass summing its legs) passes its own.

    Attributes
    ----------
    times : dict of str -> float
        Seconds per stage, in the order the stages were first timed.

    Examples
    --------
    >>> watch = Stopwatch()
    >>> with watch.lap("astar"):
    ...     pass
    >>> sorted(watch.times)
    ['astar']
    """

    def __init__(self, times: dict[str, float] | None = None) -> None:
        self.times = {} if times is None else times
        self._start = time.perf_counter()

    @contextmanager
    def lap(self, name: str) -> Iterator[None]:
        """Time the ``with`` block and add its seconds to ``times[name]``.

        A stage timed in several pieces sums them. A block left by an
        exception adds nothing (the caller's timings are discarded with it).
        """
        t = time.perf_counter()
        yield
        self.times[name] = self.times.get(name, 0.0) + (time.perf_counter() - t)

    def elapsed(self) -> float:
        """Seconds since the watch was made."""
        return time.perf_counter() - self._start


__all__ = ["Stopwatch"]
