"""The job runner: one job at a time, in order, errors reported, full queue refused."""

from __future__ import annotations

import threading
import time

from endonav.errors import EndoNavError
from endonav.web.session import JobRunner, NotRun


def test_jobs_run_one_at_a_time_in_order_and_report_progress():
    seen, spans = [], []
    runner = JobRunner(on_status=seen.append, max_queued=5)

    def job(name):
        def run(ctx):
            t0 = time.monotonic()
            ctx.progress(f"{name} halfway", 0.5)
            time.sleep(0.05)
            spans.append((name, t0, time.monotonic()))
        return run

    events = [runner.submit(n, job(n)) for n in "abc"]
    assert all(e is not None for e in events)
    assert all(e.wait(5) for e in events)
    assert [s[0] for s in spans] == ["a", "b", "c"]
    for (_, _, end), (_, start, _) in zip(spans, spans[1:]):
        assert start >= end  # never two at once
    assert any(s.running == "b" and s.message == "b halfway" and s.fraction == 0.5 for s in seen)
    assert any(s.queued == ("b", "c") for s in seen)  # the others saw what waits
    assert runner.status.running is None and runner.status.message == "c: done" and runner.status.error is None
    runner.stop()


def test_user_error_is_shown_and_the_worker_keeps_going():
    runner = JobRunner()

    def bad(ctx):
        raise EndoNavError("the kidney is outside the nasal cavity")

    def broken(ctx):
        raise ZeroDivisionError("oops")

    runner.submit("bad", bad).wait(5)
    assert runner.status.error == "the kidney is outside the nasal cavity"
    assert runner.status.message == "bad: failed"
    runner.submit("broken", broken).wait(5)
    assert runner.status.error.startswith("internal error in 'broken': ZeroDivisionError")
    runner.submit("fine", lambda ctx: None).wait(5)
    assert runner.status.error is None and runner.status.message == "fine: done"
    runner.stop()


def test_a_full_queue_refuses_more_jobs():
    release = threading.Event()
    runner = JobRunner(max_queued=1)
    runner.submit("long", lambda ctx: release.wait(5))
    time.sleep(0.1)  # "long" is running now, the queue is empty
    assert runner.submit("second", lambda ctx: None) is not None
    assert runner.submit("third", lambda ctx: None) is None
    assert runner.status.notice.startswith("'third' was not queued: 1 jobs are already waiting")
    assert runner.busy
    release.set()
    assert runner.wait_idle(5) and not runner.busy
    runner.stop()


def test_a_refusal_shows_until_the_next_job_is_queued_and_not_run_is_no_failure():
    runner = JobRunner()
    runner.refuse("execute from tab 4: tab 3 has already sent this plan")
    assert runner.status.notice == "execute from tab 4: tab 3 has already sent this plan"

    def stale(ctx):
        raise NotRun("the plan changed")

    runner.submit("execute", stale).wait(5)
    status = runner.status
    assert status.notice is None  # queueing a job clears it
    assert status.message == "execute: not run: the plan changed" and status.error is None
    assert status.to_json()["notice"] is None
    runner.stop()
