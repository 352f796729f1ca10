"""The upper bound computed beside the passes: in a forked child, the same answer, nothing lost.

* the child really is another process, and its answers (a value, an EndoNavError's message, any
  other failure) come back to the caller as they would have been raised inline;
* a child that dies without answering costs nothing but time: the side is computed inline;
* inside a daemonic process (a Dask worker) no child can be made: a thread computes it;
* an examination's bound is the same whether computed beside the passes or after them.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import threading

import numpy as np
import pytest

from endonav.errors import EndoNavError
from endonav.exam.bounds import BoundsInBackground, concurrency_mode
from endonav.exam.protocol import ExamPass, Protocol
from endonav.exam.run import ExamConfig, Examination
from tests.test_blas import blas_threads as _blas_threads

PARENT = os.getpid()


def _raise(exc):
    raise exc


def test_the_child_is_another_process_and_answers_every_side():
    bounds = BoundsInBackground()
    assert bounds.mode == "process"
    bounds.start({"left": lambda: ("left", os.getpid()), "right": lambda: ("right", np.arange(4) * 2)})
    (name, pid), seconds = bounds.result("left")
    assert name == "left" and pid != PARENT and seconds >= 0
    name, values = bounds.result("right")[0]
    assert name == "right" and values.tolist() == [0, 2, 4, 6]
    with pytest.raises(KeyError):
        bounds.result("middle")


def test_failures_come_back_as_they_were_raised():
    bounds = BoundsInBackground()
    bounds.start({"left": lambda: _raise(EndoNavError("the scope does not fit through the left nostril")),
                  "right": lambda: _raise(ZeroDivisionError("bad"))})
    with pytest.raises(EndoNavError, match="^the scope does not fit through the left nostril$"):
        bounds.result("left")
    with pytest.raises(RuntimeError, match="right upper bound failed.*ZeroDivisionError"):
        bounds.result("right")


def test_a_side_started_in_line_is_computed_by_the_caller_the_others_in_children():
    bounds = BoundsInBackground()
    bounds.start({"left": lambda: os.getpid()}, in_line=True)
    bounds.start({"right": lambda: os.getpid()})
    assert bounds.result("right")[0] != PARENT
    assert bounds.result("left")[0] == PARENT
    assert bounds.result("left")[0] == PARENT  # computed once, kept


def _in_line_in_daemon(queue):
    bounds = BoundsInBackground()
    bounds.start({"left": lambda: threading.get_ident()}, in_line=True)
    bounds.start({"right": lambda: threading.get_ident()})
    queue.put((bounds.mode, bounds.result("left")[0] == threading.get_ident(),
               bounds.result("right")[0] != threading.get_ident()))


def test_in_a_daemonic_process_the_side_in_line_is_not_left_to_the_thread():
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    worker = ctx.Process(target=_in_line_in_daemon, args=(queue,), daemon=True)
    worker.start()
    assert queue.get(timeout=60) == ("thread", True, True)
    worker.join(timeout=10)


def _die_in_child():
    if os.getpid() != PARENT:
        os._exit(3)  # the child dies without a word
    return "computed here"


def test_a_child_that_dies_is_replaced_by_the_inline_computation():
    bounds = BoundsInBackground()
    bounds.start({"left": _die_in_child})
    assert bounds.result("left")[0] == "computed here"


def _mode_in_daemon(queue):
    bounds = BoundsInBackground()
    bounds.start({"left": lambda: os.getpid()})
    queue.put((concurrency_mode(True), bounds.mode, bounds.result("left")[0] == os.getpid()))


def test_a_daemonic_process_computes_in_a_thread():
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    worker = ctx.Process(target=_mode_in_daemon, args=(queue,), daemon=True)
    worker.start()
    assert queue.get(timeout=60) == ("thread", "thread", True)  # same process: a thread of the worker
    worker.join(timeout=10)
    assert concurrency_mode(False) == "inline"


def test_the_examination_bound_is_the_same_beside_the_passes(tmp_path, demo_head):
    # dense views of their own: the bound is evaluation only, waited for after the passes (in line) or not
    config = ExamConfig(upper_bound=True, upper_bound_step_mm=3.0, upper_bound_proposals=16, save_frames=0,
                        extra_views=0, view_search="light")
    protocol = Protocol("one", (ExamPass("floor", ("inspect the inferior turbinate",)),))
    runs = {}
    before = _blas_threads()
    for background in (True, False):
        out = tmp_path / str(background)
        during = []  # BLAS threads whenever the examination reports progress
        exam = Examination(demo_head, "demo", out, ("left",), protocol, config=config,
                           progress=lambda msg: during.append(_blas_threads()), bound_in_background=background)
        assert exam._bounds.mode == ("process" if background else "inline")
        seen = []  # what the work done while the bound finishes finds on disk

        def meanwhile(out=out, background=background):
            on_disk = json.loads((out / "exam.json").read_text())["sides"]["left"]
            seen.append((len(on_disk["passes"]), (out / "left" / "upper_bound.npz").exists()))
            if not background:
                raise ZeroDivisionError("the work done meanwhile fails")

        if background:
            state = exam.run(meanwhile=meanwhile)
        else:  # its failure comes after the examination is written, bound included
            with pytest.raises(ZeroDivisionError, match="meanwhile fails"):
                exam.run(meanwhile=meanwhile)
            state = json.loads((out / "exam.json").read_text())
            assert state["complete"] and (out / "left" / "upper_bound.npz").is_file()
        assert seen == [(1, False)]  # once, every pass written, the bound not yet
        # one BLAS thread per process while it runs (endonav.blas), the caller's setting after
        assert during and all(t == {1} for t in during), during
        assert _blas_threads() == before
        bound = np.load(out / "left" / "upper_bound.npz")
        runs[background] = (state["sides"]["left"]["upper_bound"], {k: bound[k] for k in bound.files})
        side = state["sides"]["left"]
        # where the time went: the bound's own seconds, and the part of them the examination waited
        assert side["upper_bound_s"] > 0 and 0 <= side["upper_bound_wait_s"]
        if not background:  # computed when asked for: all of it is waited for
            assert side["upper_bound_wait_s"] >= side["upper_bound_s"]
    (entry_a, files_a), (entry_b, files_b) = runs[True], runs[False]
    assert entry_a == entry_b and entry_a["inferior_turbinate"] > 0
    assert files_a.keys() == files_b.keys()
    assert all(np.array_equal(files_a[k], files_b[k]) for k in files_a)


def test_what_the_caller_buffered_is_written_once(tmp_path):
    """The child must not flush a copy of the caller's buffered output (stdout a pipe, block-buffered)."""
    import subprocess
    import sys

    script = ("from endonav.exam.bounds import BoundsInBackground\n"
              "print('before the fork')\n"
              "b = BoundsInBackground(); b.start({'left': lambda: 1}); assert b.result('left')[0] == 1\n"
              "print('after')\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.splitlines() == ["before the fork", "after"]



def test_busy_while_a_child_computes_and_always_in_a_forked_copy():
    """What the examination asks before planning a pass's legs on the other core (``Examination._core_free``)."""
    bounds = BoundsInBackground()
    assert not bounds.busy()
    go = multiprocessing.get_context("fork").Event()
    bounds.start({"left": lambda: go.wait(30.0)})
    assert bounds.busy()
    # A forked copy (the child running a side's passes) must not ask the parent's children: the parent
    # is computing there, so no core is free.
    copy = BoundsInBackground(background=False)
    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=lambda: send.send((bounds.busy(), copy.busy())))
    child.start()
    assert receive.recv() == (True, True)
    child.join()
    go.set()
    bounds.result("left")
    assert not bounds.busy()
    assert not BoundsInBackground(background=False).busy()
