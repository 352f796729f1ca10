"""One command at a time: a single worker thread running the viewer's jobs in order.

Every browser tab talks to the same robot, so planning and executing are
serialized: a job submitted while another runs waits in a short queue, and
every tab sees the running job's name and progress (the viewer mirrors
:class:`JobStatus` into GUI elements shared by all clients).  The worker
thread also keeps heavy numerics off viser's event loop, so pages still load
while a pass executes.

A request that is not carried out (the queue is full, or a job finds its work
already done by another tab's job) is *not run*, which is not a failure: the
status says so in :attr:`JobStatus.notice` or as ``"<job>: not run: <why>"``.
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Callable

from endonav.errors import EndoNavError

_KEEP = object()  # "leave this status field as it is"


@dataclass(frozen=True)
class JobStatus:
    """What the worker is doing, as shown to every tab.

    Attributes
    ----------
    running : str or None
        Name of the running job.
    message : str
        Last progress line of the running (or last finished) job.
    fraction : float
        Progress of the running job in [0, 1].
    queued : tuple of str
        Names of jobs waiting, in order.
    error : str or None
        One-line error of the last finished job (``None`` if it succeeded or was not run).
    notice : str or None
        The last request that was refused without running (e.g. the queue was full); cleared
        when the next job is queued.
    """

    running: str | None = None
    message: str = "idle"
    fraction: float = 0.0
    queued: tuple = ()
    error: str | None = None
    notice: str | None = None

    def to_json(self) -> dict:
        return {"running": self.running, "message": self.message, "fraction": self.fraction,
                "queued": list(self.queued), "error": self.error, "notice": self.notice}


class NotRun(EndoNavError):
    """Raised by a job that finds nothing left to do (another job did it): reported as not run, not failed."""


@dataclass
class _Job:
    name: str
    run: Callable[["JobContext"], None]
    done: threading.Event = field(default_factory=threading.Event)


class JobContext:
    """Handed to a running job to report progress."""

    def __init__(self, runner: "JobRunner"):
        self._runner = runner

    def progress(self, message: str, fraction: float | None = None) -> None:
        self._runner._update(message=message, fraction=_KEEP if fraction is None else fraction)


class JobRunner:
    """A FIFO of jobs run one at a time on a daemon worker thread.

    Parameters
    ----------
    on_status : callable(JobStatus), optional
        Called (from the worker thread or the submitting thread) on every change.
    max_queued : int
        Jobs allowed to wait; more are refused with a message.
    """

    def __init__(self, on_status: Callable[[JobStatus], None] | None = None, max_queued: int = 3):
        self._on_status = on_status or (lambda s: None)
        self._max_queued = max_queued
        self._queue: "queue.Queue[_Job | None]" = queue.Queue()
        self._lock = threading.Lock()
        self._waiting: list[str] = []
        self._status = JobStatus()
        self._thread = threading.Thread(target=self._work, name="endonav-web-jobs", daemon=True)
        self._thread.start()

    @property
    def status(self) -> JobStatus:
        return self._status

    @property
    def busy(self) -> bool:
        s = self._status
        return s.running is not None or bool(s.queued)

    def submit(self, name: str, run: Callable[[JobContext], None]) -> threading.Event | None:
        """Queue a job; returns an event set when it has finished, or ``None`` if the queue is full.

        A refused job is reported in :attr:`JobStatus.notice`; an accepted one clears the notice.
        """
        with self._lock:
            full = len(self._waiting) >= self._max_queued
            if not full:
                job = _Job(name, run)
                self._waiting.append(name)
                self._queue.put(job)
        if full:
            self.refuse(f"{name!r} was not queued: {self._max_queued} jobs are already waiting; "
                        "wait for the running command")
            return None
        self._update(notice=None)
        return job.done

    def refuse(self, notice: str) -> None:
        """Report a request that is not carried out (shown to every tab until the next job is queued)."""
        self._update(notice=notice)

    def wait_idle(self, timeout_s: float = 60.0) -> bool:
        """Block until no job runs or waits (for tests and scripts)."""
        t_end = time.monotonic() + timeout_s
        while self.busy:
            if time.monotonic() > t_end:
                return False
            time.sleep(0.02)
        return True

    def stop(self) -> None:
        self._queue.put(None)

    # ----------------------------------------------------------- worker
    def _update(self, running=_KEEP, message=_KEEP, fraction=_KEEP, error=_KEEP, notice=_KEEP) -> None:
        with self._lock:
            s = self._status
            self._status = JobStatus(
                running=s.running if running is _KEEP else running,
                message=s.message if message is _KEEP else message,
                fraction=s.fraction if fraction is _KEEP else float(min(max(fraction, 0.0), 1.0)),
                queued=tuple(self._waiting),
                error=s.error if error is _KEEP else error,
                notice=s.notice if notice is _KEEP else notice)
            status = self._status
        try:
            self._on_status(status)
        except Exception:  # a broken display must not kill the worker
            traceback.print_exc()

    def _work(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            with self._lock:
                self._waiting.remove(job.name)
            self._update(running=job.name, message=f"{job.name}: started", fraction=0.0, error=None)
            error, msg = None, f"{job.name}: done"
            try:
                job.run(JobContext(self))
            except NotRun as exc:
                msg = f"{job.name}: not run: {exc}"
            except EndoNavError as exc:
                error = str(exc)
            except Exception as exc:  # keep serving; show what broke
                traceback.print_exc()
                error = f"internal error in {job.name!r}: {type(exc).__name__}: {exc}"
            if error:
                msg = f"{job.name}: failed"
            self._update(running=None, message=msg, fraction=0.0 if error else 1.0, error=error)
            job.done.set()


__all__ = ["JobRunner", "JobStatus", "JobContext", "NotRun"]
