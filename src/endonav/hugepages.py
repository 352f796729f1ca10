"""No transparent-huge-page advice for NumPy's arrays.

On Linux NumPy advises the kernel (``madvise(MADV_HUGEPAGE)``) to back every
array of 4 MiB or more with 2 MiB pages. endonav makes many such arrays for a
moment (the batched shafts, rays and samples of the view searches, the
coverage's frame × sample tables) and the kernel faults in and zeroes fresh
huge pages for each. Measured on the demo head, 2.7/0 scope, one process
(docs/benchmarks.md): the left side's preparation took 9.4 s of wall time with
5.9 s in the kernel (``perf``: 30 % of the samples in ``clear_page_erms``
under ``folio_zero_user``, called from NumPy's arithmetic on new arrays), and
5.8 s with 0.9 s in the kernel without the advice. Nothing else changes: the
arrays and results are the same.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

#: The variable NumPy reads when it is imported ("0": no huge-page advice); a value the user set is kept.
HUGEPAGE_VARIABLE = "NUMPY_MADVISE_HUGEPAGE"


def no_hugepages_by_default() -> None:
    """Ask NumPy, when this process (or a child) imports it, for no huge-page advice, unless the user said otherwise.

    Call before NumPy is imported (the command line does); an imported NumPy keeps its
    setting (:func:`no_hugepage_advice` changes that one).
    """
    os.environ.setdefault(HUGEPAGE_VARIABLE, "0")


def _setter():
    try:
        from numpy._core import multiarray
    except ImportError:  # NumPy < 2
        from numpy.core import multiarray
    return getattr(multiarray, "_set_madvise_hugepage", None)


@contextmanager
def no_hugepage_advice():
    """Within the block NumPy gives no huge-page advice for the arrays it makes; the caller's setting after.

    Process-wide while the block runs (a child forked inside it inherits it). Where
    NumPy has no such setting (not Linux, or another version), the block changes nothing.
    """
    set_advice = _setter()
    if set_advice is None:
        yield
        return
    before = set_advice(False)
    try:
        yield
    finally:
        set_advice(before)


__all__ = ["HUGEPAGE_VARIABLE", "no_hugepage_advice", "no_hugepages_by_default"]
