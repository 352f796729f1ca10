"""Forked children that start with everything the caller has built (a head's volumes, caches, the arm).

Used where work runs beside the caller on the other core: the upper bound and a
side's passes (:mod:`endonav.exam.bounds`), a pass's later legs
(:mod:`endonav.planning.legs_ahead`).
"""

from __future__ import annotations

import multiprocessing
import sys

__all__ = ["can_fork", "fork_context"]


def can_fork() -> bool:
    """Whether a child can be forked here: Linux, and not a daemonic process (a Dask worker may have none)."""
    return sys.platform.startswith("linux") and not multiprocessing.current_process().daemon


def fork_context():
    """The ``fork`` multiprocessing context, with stdout and stderr flushed first.

    A child forked with text still buffered would write a copy of it when it exits.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    return multiprocessing.get_context("fork")
