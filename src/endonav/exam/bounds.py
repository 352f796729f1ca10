"""The visibility upper bound's search of each side, computed beside the passes.

The search (:func:`~endonav.evaluation.upper_bound.upper_bound_search`) is the
longest single computation of an examination (15–30 s per side on the demo
head). It gives the side's bound (evaluation: no pass needs it) and, by default,
the dense views the examination chooses from (``ExamConfig.view_search``: the
side's preparation waits for it). It runs in the background, one side per child,
so the second side's search uses the other core while the first side's
preparation waits and its passes are planned and executed. Same inputs, same
code, same result as computing it in line: only *when* it is computed changes.

Where it runs
-------------
``"process"`` (Linux, not inside a daemonic process such as a Dask worker): a
forked child that inherits the head and everything already built for it (free
space, SDF, ray caster), computes the queued sides in order and sends each
bound back through a pipe. A thread would share the GIL with the passes: the
Python parts of both would take turns (measured on the demo head: 1.3× rather
than 2×). ``"thread"`` where a child process cannot be made, ``"inline"`` when
the caller asks for no concurrency (the bound computed when it is asked for,
in the caller's thread: timing studies, where nothing may share the CPU with
planning). A child that dies without answering is replaced by the inline
computation, so a bound is never lost to the concurrency.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from endonav.anatomy.ontology import Side
from endonav.errors import EndoNavError
from endonav.forking import can_fork, fork_context


@dataclass
class _Job:
    side: Side
    compute: Callable[[], object]
    done: threading.Event = field(default_factory=threading.Event)
    value: object = None
    error: BaseException | None = None
    seconds: float = 0.0
    started: bool = False  # in thread mode: computed by the background thread (not in line)


def concurrency_mode(background: bool) -> str:
    """``"process"``, ``"thread"`` or ``"inline"``: how :class:`BoundsInBackground` runs here."""
    if not background:
        return "inline"
    if can_fork():
        return "process"  # fork: the child starts with the head's caches, nothing is pickled to it
    return "thread"


def _compute(job: _Job) -> None:
    t0 = time.perf_counter()
    try:
        job.value = job.compute()
    except BaseException as exc:  # handed to the caller of result(), who decides what it means
        job.error = exc
    job.seconds = time.perf_counter() - t0
    job.done.set()


def _child(jobs: list, conn) -> None:
    """The forked child: compute each job in order and send ``(side, value, error, seconds)``."""
    for job in jobs:
        _compute(job)
        error = job.error  # sent as a plain type with its message: it must unpickle in the parent
        if error is not None:
            error = EndoNavError(str(error)) if isinstance(error, EndoNavError) else RuntimeError(repr(error))
        try:
            conn.send((job.side, job.value, error, job.seconds))
        except Exception as exc:  # an unpicklable answer: the parent computes this side itself
            conn.send((job.side, None, _Unsent(repr(exc)), job.seconds))
    conn.close()


class _Unsent(Exception):
    """The child could not send its answer (the parent computes the side itself)."""


class BoundsInBackground:
    """Upper bounds computed beside the caller, asked for by side (see module docstring).

    Any per-side work can run so (the examination runs a later side's passes beside the first
    side's the same way, :meth:`~endonav.exam.run.Examination._start_sides_ahead`).

    Parameters
    ----------
    background : bool
        False: each bound is computed when it is asked for, in the caller's thread.
    name : str
        The child process's name.
    what : str
        What is computed, as a failure names it ("the left upper bound failed: ...").
    """

    def __init__(self, background: bool = True, name: str = "endonav-upper-bound", what: str = "upper bound"):
        self.mode = concurrency_mode(background)
        self.name, self.what = name, what
        self._jobs: dict[Side, _Job] = {}
        self._pipes: list = []  # (connection, child process, sides it owes), process mode
        self._pid = os.getpid()  # the process whose children those are

    def start(self, jobs: dict[Side, Callable[[], object]], in_line: bool = False) -> None:
        """Start computing ``jobs`` (side -> ``compute()``, in order) beside the caller; sides already started are kept.

        ``in_line``: only register them, to be computed in the caller when asked for (the
        caller would wait for them anyway: its core computes one while the children do the rest).
        """
        new = [_Job(side, compute) for side, compute in jobs.items() if side not in self._jobs]
        for job in new:
            self._jobs[job.side] = job
        if not new or self.mode == "inline" or in_line:
            return
        if self.mode == "process":
            ctx = fork_context()
            receive, send = ctx.Pipe(duplex=False)
            child = ctx.Process(target=_child, args=(new, send), name=self.name, daemon=True)
            child.start()
            send.close()  # the child holds the sending end: EOF here means it is gone
            self._pipes.append((receive, child, {job.side for job in new}))
            return
        for job in new:
            job.started = True
        threading.Thread(target=lambda: [_compute(job) for job in new], name=self.name,
                         daemon=True).start()

    def busy(self) -> bool:
        """Whether anything started here is still being computed beside the caller (a core taken)."""
        if os.getpid() != self._pid:
            return True  # a forked copy (a side's passes beside the first side's): the parent has the other core
        if self.mode == "process":
            return any(owed and child.is_alive() for _, child, owed in self._pipes)
        return self.mode == "thread" and any(job.started and not job.done.is_set() for job in self._jobs.values())

    def stop(self) -> None:
        """End the children still computing (their answers are not wanted any more)."""
        for _, child, owed in self._pipes:
            if child.is_alive():
                child.terminate()
                child.join(timeout=5.0)
            owed.clear()

    def _receive(self, side: Side) -> None:
        """Read the child's answers until ``side``'s arrives (or the child is gone)."""
        for receive, child, owed in self._pipes:
            if side not in owed:
                continue
            while side in owed:
                try:
                    got, value, error, seconds = receive.recv()
                except (EOFError, OSError):  # the child died: what it owes is computed here
                    owed.clear()
                    child.join(timeout=1.0)
                    return
                owed.discard(got)
                job = self._jobs[got]
                if isinstance(error, _Unsent):
                    continue  # left undone: result() computes it inline
                job.value, job.error, job.seconds = value, error, seconds
                job.done.set()
            if not owed:
                child.join(timeout=1.0)

    def result(self, side: Side):
        """The side's bound (waiting for it), re-raising what its computation raised.

        Returns
        -------
        (value, seconds)
            What ``compute()`` returned and the seconds it took.

        Raises
        ------
        EndoNavError
            As the bound raises it; KeyError when the side was never started.
        """
        job = self._jobs[side]
        if self.mode == "process" and not job.done.is_set():
            self._receive(side)
        if not job.done.is_set() and (self.mode != "thread" or not job.started):
            _compute(job)  # in line, or the child could not answer
        job.done.wait()
        if job.error is not None:
            if isinstance(job.error, EndoNavError):
                raise job.error
            raise RuntimeError(f"the {side} {self.what} failed: {job.error!r}") from job.error
        return job.value, job.seconds
