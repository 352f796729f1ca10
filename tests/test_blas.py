"""One BLAS thread per process (endonav.blas): limited inside the block and restored after, inherited by a
forked child, and the command line's default for every BLAS loaded later unless the user set one."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from threadpoolctl import threadpool_info

from endonav.blas import one_blas_thread
from endonav.exam.bounds import BoundsInBackground


def blas_threads() -> set[int]:
    """Thread counts of every BLAS loaded in this process."""
    return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}


def test_the_block_uses_one_thread_and_the_caller_gets_its_own_back():
    import scipy.linalg  # noqa: F401  (SciPy's own OpenBLAS, beside NumPy's)

    before = blas_threads()
    with one_blas_thread():
        assert blas_threads() == {1}
    assert blas_threads() == before


def test_a_child_forked_inside_the_block_keeps_one_thread():
    with one_blas_thread():
        bounds = BoundsInBackground()
        bounds.start({"left": lambda: sorted(blas_threads())})
        threads, _ = bounds.result("left")
    assert bounds.mode == "process" and threads == [1]


def _fresh_process(code: str, env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


_PROBE = ("import endonav.cli.main, json, os, numpy, scipy.linalg, threadpoolctl; "
          "print(json.dumps({'env': os.environ.get('OPENBLAS_NUM_THREADS'), 'threads': sorted({l['num_threads'] "
          "for l in threadpoolctl.threadpool_info() if l['user_api'] == 'blas'})}))")


def test_the_command_line_asks_every_blas_it_loads_for_one_thread():
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    got = _fresh_process(_PROBE, env)
    assert got == {"env": "1", "threads": [1]}


def test_a_thread_count_the_user_set_is_kept():
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}
    got = _fresh_process(_PROBE, env)
    assert got == {"env": "2", "threads": [2]}
