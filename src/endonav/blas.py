"""One BLAS thread per process.

endonav's linear algebra is thin: (N, 3) point sets, (poses × samples)
float32 products of a few columns, 6 × 7 Jacobians. OpenBLAS splits such
products over its threads and then keeps them spinning, so a second thread
buys no time and takes a core from the process beside it. Measured on the demo
head, 2 cores (docs/benchmarks.md): the visibility upper bound of one side
alone takes 11.5 s of wall time either way, but 18.3 s of CPU with two BLAS
threads against 11.5 s with one; with the bound computed beside the passes
(two processes) the whole examination took 66.8 s with two BLAS threads per
process and 46.0 s with one. endonav's parallel work is done by processes (the
bound's child, Dask workers), each with one BLAS thread.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

#: The variables OpenBLAS and MKL read when they load; a value the user set is kept.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread_by_default() -> None:
    """Ask every BLAS this process (and its children) loads from now on for one thread, unless the user said otherwise.

    Call before NumPy is imported (the command line does); a library already
    loaded keeps its threads (:func:`one_blas_thread` limits those).
    """
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


@contextmanager
def one_blas_thread():
    """Within the block, every BLAS loaded in the process uses one thread (threadpoolctl); restored after."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


__all__ = ["BLAS_THREAD_VARIABLES", "one_blas_thread", "one_blas_thread_by_default"]
