"""Cohort studies on a real Dask LocalCluster: the table, a lost worker, resuming, and equality with a direct run.

One study (three phantoms and a broken head, a worker killed mid-study) serves every test: the machine
this runs on may have two busy cores, and each examination takes seconds even with the tiny settings.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from endonav.study.cohort import (
    COLUMNS,
    CohortTask,
    examine_head,
    read_table,
    run_cohort,
)
from endonav.study.spec import parse_heads
from tests.study.conftest import SIDES, TINY_CONFIG, TINY_PROTOCOL, log_lines, tiny

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(tmp_path_factory, broken_head):
    """Three phantoms and a head that fails, from a manifest, on a local cluster of 2 worker processes.

    The study runs in a thread; once the first task has started, its worker process is killed
    (SIGKILL): the study must lose nothing. Returns (heads, out, result, progress calls, killed (head, pid)).
    """
    root = tmp_path_factory.mktemp("cohort")
    manifest = root / "heads.csv"
    manifest.write_text(f"head,sides\nphantom:0,left\nphantom:1,\nphantom:2,left\n{broken_head},\n")
    heads = parse_heads(str(manifest))
    out = root / "study"
    seen, box = [], {}

    def run():
        try:
            box["result"] = run_cohort(heads, out, workers=2, progress=lambda d, t, o: seen.append((d, t, o)),
                                       **tiny())
        except BaseException as exc:  # noqa: BLE001 - re-raised below, in the test's thread
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    deadline = time.monotonic() + 90
    while not log_lines(out, "start") and time.monotonic() < deadline and t.is_alive():
        time.sleep(0.1)
    first = log_lines(out, "start")[0]
    victim = (first[1], int(first[5]))
    time.sleep(1.0)  # the task is under way (loading its head)
    assert not [e for e in log_lines(out, "end") if e[1] == victim[0]]
    os.kill(victim[1], signal.SIGKILL)
    t.join(240)
    assert not t.is_alive()
    if "error" in box:
        raise box["error"]
    return heads, out, box["result"], seen, victim


def test_a_study_of_three_heads_on_two_worker_processes(study, broken_head):
    heads, out, result, seen, _ = study
    rows = read_table(out)
    assert list(rows[0]) == [n for n, _ in COLUMNS]
    done = [r for r in rows if r["status"] != "error"]
    assert [(r["head"], r["side"], r["pass_index"], r["trial"]) for r in done] == [
        (f"phantom:{s}", "left", 1, 0) for s in range(3)]
    for r in done:
        assert r["pass_name"] == "nasal cavity" and r["scope"] == "4.0/0" and r["error"] is None
        assert r["status"] in ("done", "refused", "failed")
        if r["status"] == "done":
            assert r["coverage_inferior_turbinate"] > 0 and r["execution_s"] > 0 and r["planning_s"] > 0
            assert r["peak_force_n"] is not None and r["min_hard_clearance_mm"] is not None
        assert r["head_dir"] == f"heads/{r['head'].replace(':', '-')}"
        assert (out / r["head_dir"] / "exam.json").is_file()
    assert sum(r["status"] == "done" for r in done) >= 2
    # the failing head is one row with its error, and the study went on
    (bad,) = [r for r in rows if r["status"] == "error"]
    assert bad["head"] == str(broken_head.resolve()) and bad["error"] and bad["side"] is None
    assert [o.head.name for o in result.errors] == ["broken"]
    # progress: once before the tasks, then once per task; two worker processes ran them
    assert [(d, t) for d, t, _ in seen] == [(k, 4) for k in range(5)]
    state = json.loads((out / "cohort.json").read_text())
    assert state["counts"] == {"done": 3, "error": 1, "pending": 0}
    assert state["cluster"] == {"local_workers": 2}
    assert state["heads"]["broken"]["state"] == "error" and "Traceback" in state["heads"]["broken"]["traceback"]
    starts = log_lines(out, "start")
    assert {s[1] for s in starts} == {"broken", "phantom-0", "phantom-1", "phantom-2"}
    assert len({s[5] for s in starts}) >= 2  # worker processes (one was killed and replaced, see test_b)
    assert not list(out.glob("*.tmp"))


def test_b_a_killed_worker_loses_nothing(study):
    heads, out, result, _, (victim, pid) = study
    assert victim in ("phantom-0", "phantom-1")
    starts = [s for s in log_lines(out, "start") if s[1] == victim]
    assert len(starts) == 2 and int(starts[0][5]) == pid and int(starts[1][5]) != pid  # it ran again elsewhere
    ends = [e for e in log_lines(out, "end") if e[1].startswith("phantom-")]
    assert sorted(e[1] for e in ends) == ["phantom-0", "phantom-1", "phantom-2"]  # each finished once
    assert all(int(e[5]) != pid for e in ends)
    assert [o.head.name for o in result.outcomes if o.status == "done"] == ["phantom-0", "phantom-1", "phantom-2"]
    # nothing lost: every head's rows are in the table
    rows = read_table(out)
    assert [(r["head"], r["side"]) for r in rows[:3]] == [(f"phantom:{k}", "left") for k in range(3)]


def test_c_a_resumed_study_runs_no_finished_task_again(study):
    heads, out, result, _, _ = study
    before = read_table(out)
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("heads/*/exam.json")}
    n_starts = len(log_lines(out, "start"))
    from distributed import LocalCluster

    # continued on an existing cluster this time (--scheduler)
    with LocalCluster(n_workers=1, processes=True, threads_per_worker=1, dashboard_address=None,
                      silence_logs=40) as cluster:
        again = run_cohort(heads, out, scheduler=cluster.scheduler_address, **tiny())
    # only the head that failed is tried again; the finished ones are read, not examined
    assert again.submitted == 1
    new = log_lines(out, "start")[n_starts:]
    assert [s[1] for s in new] == ["broken"]
    assert {p: p.stat().st_mtime_ns for p in out.glob("heads/*/exam.json")} == stamps
    assert [o.reused for o in again.outcomes] == [True, True, True, False]
    assert read_table(out) == before
    state = json.loads((out / "cohort.json").read_text())
    assert state["counts"] == {"done": 3, "error": 1, "pending": 0}
    assert state["heads"]["phantom-0"]["reused"] and state["heads"]["phantom-0"]["worker"]  # the earlier record
    # and a task that finds its examination complete returns it untouched (tasks are idempotent)
    h = heads[0]
    task = CohortTask(h, str(out / "heads" / h.name), SIDES, "4.0/0", TINY_CONFIG, TINY_PROTOCOL)
    got = examine_head(task)
    assert got["reused"] is True and got["state"]["complete"] is True
    assert {p: p.stat().st_mtime_ns for p in out.glob("heads/*/exam.json")} == stamps


def test_d_a_cohort_task_equals_a_direct_examination(study, tmp_path):
    from endonav.anatomy.head import resolve_head
    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.exam.run import Examination

    out = study[1]
    direct = Examination(resolve_head("phantom:0"), "phantom:0", tmp_path / "direct", SIDES, TINY_PROTOCOL,
                         scope_from_spec("4.0/0"), TINY_CONFIG).run(resume=True)
    cohort = json.loads((out / "heads" / "phantom-0" / "exam.json").read_text())
    for side in SIDES:
        a, b = direct["sides"][side], cohort["sides"][side]
        assert a["coverage"] == b["coverage"] and a["soft_coverage"] == b["soft_coverage"]
        assert [p["status"] for p in a["passes"]] == [p["status"] for p in b["passes"]]
        assert [(p.get("stage"), p.get("reason")) for p in a["passes"]] == \
            [(p.get("stage"), p.get("reason")) for p in b["passes"]]
        assert [p.get("execution_s") for p in a["passes"]] == [p.get("execution_s") for p in b["passes"]]
    (row,) = [r for r in read_table(out) if r["head"] == "phantom:0"]
    last = direct["sides"]["left"]
    assert row["status"] == last["passes"][0]["status"]
    assert {k: row[f"coverage_{k}"] for k in last["coverage"]} == last["coverage"]
