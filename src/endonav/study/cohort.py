"""Cohort studies: one examination per head, run as tasks on Dask distributed.

:func:`run_cohort` examines every head of a study (see :mod:`endonav.study.spec`)
with the same protocol, scope and settings. Each head is one task
(:func:`examine_head`): it runs an :class:`~endonav.exam.run.Examination`
into ``DIR/heads/<name>/`` with ``resume=True``, so a task that is run again
(its worker was lost, the study was interrupted) continues from the last
finished pass instead of starting over, and a head whose ``exam.json`` is
complete is never examined again: the parent reads it instead of submitting
it, and a task that finds it complete returns it as it is.

The tasks run on a :class:`distributed.LocalCluster` of worker processes (one
thread each: the examination is CPU-bound Python and NumPy) or on an existing
cluster (``scheduler``: its address; the workers must have endonav installed
and see ``DIR`` at the same path, e.g. on a shared file system).

What the study writes in ``DIR``:

``cohort.parquet``
    One row per head × side × pass × trial (:data:`COLUMNS`): the pass's status,
    stage and reason, the coverage of each reported structure for that side after
    the pass, planning and execution time, the executed contact figures, the side's
    visibility upper bound. ``trial`` is 0 for the nominal examination (robustness
    trials will number theirs from 1). A head whose task failed is one row with
    ``status`` ``"error"`` and the ``error``. Rewritten atomically (a temporary file,
    then :func:`os.replace`) as each task ends, so an interrupted study keeps what it did.
``cohort.json``
    The settings and each head's state (``pending``, ``done`` or ``error``).
``tasks.log``
    One line per task start and end, written by the workers (which process ran
    which head, and how often: a lost worker's task starts twice).
``heads/<name>/``
    Each head's examination folder (``exam.json`` and the pass files).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import json
import os
import socket
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from endonav.errors import EndoNavError
from endonav.exam.protocol import Protocol
from endonav.exam.run import REPORTED, ExamConfig, Examination
from endonav.study.spec import HeadEntry, parse_sides

__all__ = [
    "COLUMNS",
    "CohortResult",
    "CohortTask",
    "HeadOutcome",
    "check_scheduler",
    "exam_rows",
    "examine_head",
    "read_table",
    "run_cohort",
]

TABLE_FILE = "cohort.parquet"
STATE_FILE = "cohort.json"
LOG_FILE = "tasks.log"
HEADS_DIR = "heads"
FORMAT = "endonav-cohort"

COVERAGE_COLUMNS = tuple(f"coverage_{s}" for s in REPORTED)
UPPER_BOUND_COLUMNS = tuple(f"upper_bound_{s}" for s in REPORTED)

#: The table's columns and their types (pyarrow type names).
COLUMNS = (
    ("head", "string"), ("head_dir", "string"), ("trial", "int32"), ("side", "string"),
    ("pass_index", "int32"), ("pass_name", "string"), ("status", "string"), ("stage", "string"),
    ("reason", "string"),
    *((c, "float64") for c in COVERAGE_COLUMNS),
    ("planning_s", "float64"), ("execution_s", "float64"), ("preparation_s", "float64"),
    ("max_indentation_mm", "float64"), ("min_hard_clearance_mm", "float64"), ("peak_force_n", "float64"),
    *((c, "float64") for c in UPPER_BOUND_COLUMNS),
    ("scope", "string"), ("error", "string"),
    # robustness trials (endonav.study.trials); None on the rows of the nominal examination
    ("sigma_registration_mm", "float64"), ("sigma_calibration_mm", "float64"), ("congestion_change", "float64"),
    ("robust", "bool_"), ("planning_margin_mm", "float64"), ("hard_violation", "bool_"), ("bone_contact", "bool_"),
    ("indentation_violation", "bool_"), ("monitor_stop", "bool_"), ("monitor_check", "string"),
    ("coverage_lost", "float64"), ("tre_rms_mm", "float64"), ("tip_error_rms_mm", "float64"), ("trial_s", "float64"),
)


@dataclass(frozen=True)
class CohortTask:
    """What one task needs: a head, where to write, and the study's settings (all picklable)."""

    head: HeadEntry
    out_dir: str
    sides: tuple[str, ...]
    scope: str
    config: ExamConfig
    protocol: Protocol
    arm: str = "auto"
    trial: int = 0
    log_file: str | None = None


@dataclass
class HeadOutcome:
    """One head's result as the parent sees it."""

    head: HeadEntry
    status: str  # "done" or "error"
    rows: list[dict]
    error: str | None = None
    traceback: str | None = None
    reused: bool = False  # read from an earlier run, not examined now
    elapsed_s: float | None = None
    worker: str | None = None
    warnings: list[str] = field(default_factory=list)


@dataclass
class CohortResult:
    """What :func:`run_cohort` did."""

    out: Path
    outcomes: list[HeadOutcome]
    submitted: int

    @property
    def rows(self) -> list[dict]:
        return [r for o in self.outcomes for r in o.rows]

    @property
    def errors(self) -> list[HeadOutcome]:
        return [o for o in self.outcomes if o.status == "error"]


# ----------------------------------------------------------------- the task (runs on a worker)
class _CohortExamination(Examination):
    """An examination that also records, in each pass's record, the side's coverage after the pass."""

    def run_pass(self, side, k, exam_pass, coverage, q_start):
        record, q = super().run_pass(side, k, exam_pass, coverage, q_start)
        record["coverage_after"] = _by_name(coverage.coverage())
        return record, q


def _by_name(values: dict) -> dict[str, float]:
    from endonav.anatomy.ontology import parse_structure_key

    return {parse_structure_key(k)[0]: round(float(v), 2) for k, v in values.items()}


def _log(path: str | None, text: str) -> None:
    """Append one line to the study's task log (one write of a short line: atomic between processes)."""
    if not path:
        return
    line = f"{_dt.datetime.now().isoformat(timespec='seconds')} {text}\n"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)
    except OSError:
        pass  # the log is informative only


def finished_exam(out_dir, head: HeadEntry, sides, protocol: Protocol) -> dict | None:
    """The complete ``exam.json`` of this head, sides and protocol in ``out_dir``, or None."""
    path = Path(out_dir) / "exam.json"
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(state, dict) or state.get("complete") is not True or state.get("head") != head.head:
        return None
    try:
        names = [p["name"] for p in state["protocol"]["passes"]]
        entries = {s: state["sides"][s] for s in sides}
        if names != [p.name for p in protocol.passes]:
            return None
        if any(len(e["passes"]) != len(names) for e in entries.values()):
            return None
    except (KeyError, TypeError):
        return None
    return state


def examine_head(task: CohortTask) -> dict:
    """Run (or resume) one head's examination; the cohort's task, run on a worker.

    Idempotent: a complete examination in ``task.out_dir`` is returned as it is; an
    unfinished one is continued. An exception is not raised but returned (``error``,
    one line, and ``traceback``), so that every failure reaches the parent the same way.

    Returns
    -------
    dict
        ``state`` (the ``exam.json``), ``reused``, ``elapsed_s``, ``worker``, ``warnings``;
        or ``error`` and ``traceback``.
    """
    t0 = time.perf_counter()
    head = task.head
    worker = f"{socket.gethostname()}:{os.getpid()}"
    _log(task.log_file, f"start {head.name} trial {task.trial} pid {os.getpid()} host {socket.gethostname()}")
    warnings: list[str] = []
    try:
        sides = task.head.sides or task.sides
        state = finished_exam(task.out_dir, head, sides, task.protocol)
        reused = state is not None
        if state is None:
            from endonav.anatomy.head import resolve_head
            from endonav.endoscope.catalogue import scope_from_spec

            anatomy = resolve_head(head.head, head.labelmap)
            exam = _CohortExamination(anatomy, head.head, Path(task.out_dir), sides, task.protocol,
                                      scope_from_spec(task.scope), task.config, warn=warnings.append, arm=task.arm)
            state = exam.run(resume=True)
    except Exception as exc:  # noqa: BLE001 - any failure of this head is recorded, the study goes on
        msg = str(exc).splitlines()[0] if str(exc).strip() else ""
        error = msg if isinstance(exc, EndoNavError) else f"{type(exc).__name__}: {msg}".rstrip(": ")
        _log(task.log_file, f"error {head.name} trial {task.trial} pid {os.getpid()}: {error}")
        return {"error": error, "traceback": traceback.format_exc(), "elapsed_s": time.perf_counter() - t0,
                "worker": worker, "warnings": warnings}
    _log(task.log_file, f"end {head.name} trial {task.trial} pid {os.getpid()}{' (already complete)' if reused else ''}")
    return {"state": state, "reused": reused, "elapsed_s": time.perf_counter() - t0, "worker": worker,
            "warnings": warnings}


# ----------------------------------------------------------------- the table
def _num(value) -> float | None:
    return None if value is None else float(value)


def _empty_row(head: HeadEntry, head_dir: str, scope: str, trial: int) -> dict:
    row = {name: None for name, _ in COLUMNS}
    row.update({"head": head.head, "head_dir": head_dir, "trial": trial, "scope": scope})
    return row


def exam_rows(state: dict, head: HeadEntry, head_dir: str, scope: str, trial: int = 0, sides=None) -> list[dict]:
    """The table's rows of one examination: one per side × pass, in order.

    The coverage after a pass is its record's ``coverage_after`` (written by the cohort's
    examination); a pass not run on the robot (a side the scope cannot serve) leaves the
    coverage as it was; without any such record (an examination run elsewhere) only the
    last pass of a side has it, from the side's coverage.
    """
    rows = []
    for side in sides or list(state.get("sides", {})):
        entry = state["sides"].get(side)
        if entry is None:
            continue
        passes = entry.get("passes", [])
        tracked = any("coverage_after" in p for p in passes)
        carry = {s: 0.0 for s in entry.get("coverage") or {}} if tracked else None
        bound = entry.get("upper_bound") or {}
        for k, p in enumerate(passes, start=1):
            cov = p.get("coverage_after")
            if cov is None:
                cov = carry if tracked else (entry.get("coverage") if k == len(passes) else None)
            carry = cov
            contact = p.get("contact") or {}
            row = _empty_row(head, head_dir, scope, trial)
            row.update({
                "side": side, "pass_index": k, "pass_name": p.get("name"), "status": p.get("status", "done"),
                "stage": p.get("stage"), "reason": p.get("reason"), "planning_s": _num(p.get("planning_s")),
                "execution_s": _num(p.get("execution_s")), "preparation_s": _num(entry.get("preparation_s")),
                "max_indentation_mm": _num(contact.get("max_indentation_mm")),
                "min_hard_clearance_mm": _num(contact.get("min_hard_clearance_mm")),
                "peak_force_n": _num(contact.get("peak_force_n")),
            })
            for s in REPORTED:
                row[f"coverage_{s}"] = _num((cov or {}).get(s))
                row[f"upper_bound_{s}"] = _num(bound.get(s))
            rows.append(row)
    return rows


def _error_row(head: HeadEntry, head_dir: str, scope: str, trial: int, error: str) -> dict:
    row = _empty_row(head, head_dir, scope, trial)
    row.update({"status": "error", "error": error})
    return row


def _schema():
    import pyarrow as pa

    return pa.schema([(name, getattr(pa, kind)()) for name, kind in COLUMNS])


def write_table(rows: list[dict], path: Path) -> None:
    """Write the rows as Parquet, atomically (a temporary file beside it, then :func:`os.replace`)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(pa.Table.from_pylist(rows, schema=_schema()), tmp)
    os.replace(tmp, path)


def read_table(out_dir) -> list[dict]:
    """The rows of a study's ``cohort.parquet``."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out_dir) / TABLE_FILE).to_pylist()


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


# ----------------------------------------------------------------- checks before any work
def check_scheduler(address: str, timeout_s: float = 5.0) -> dict:
    """Check that a Dask scheduler answers at ``address``; returns its identity (``n_workers``, ...).

    The whole check (connecting, the handshake, the reply) is bounded by about ``timeout_s``,
    so an address nothing listens on, or where something else answers (or nothing does), is
    an error within seconds instead of a hang; a refused connection or an unknown host at once.

    Raises
    ------
    EndoNavError
        A malformed address, no scheduler answering there in time.
    """
    import asyncio

    from distributed.comm import connect
    from distributed.comm.addressing import parse_address, parse_host_port

    text = str(address).strip()
    if not text:
        raise EndoNavError("--scheduler is empty; expected a scheduler address such as tcp://10.0.0.5:8786")
    try:
        scheme, loc = parse_address(text)
        host_port = parse_host_port(loc) if scheme in ("tcp", "tls") else None
    except (ValueError, TypeError) as exc:
        raise EndoNavError(f"--scheduler {text!r} is not a scheduler address ({str(exc).splitlines()[0]}); "
                           "expected e.g. tcp://10.0.0.5:8786") from None
    unreachable = (f"--scheduler {text}: cannot reach a Dask scheduler there ({{}}; connection timeout "
                   f"{timeout_s:g} s); start one with 'dask scheduler' or leave --scheduler out for a local cluster")
    t0 = time.monotonic()
    if host_port is not None:  # a refused connection or an unknown host is said at once, not after the timeout
        try:
            socket.create_connection(host_port, timeout=timeout_s).close()
        except OSError as exc:
            raise EndoNavError(unreachable.format(exc.strerror or str(exc) or type(exc).__name__)) from None

    left = max(1.0, timeout_s - (time.monotonic() - t0))  # the whole check takes at most about timeout_s

    async def identity():
        comm = await connect(text, timeout=left)
        try:
            await comm.write({"op": "identity"})
            return await comm.read()
        finally:
            comm.abort()

    not_dask = (f"--scheduler {text}: what answered there is not a Dask scheduler ({{}}); expected the address "
                "'dask scheduler' prints, e.g. tcp://10.0.0.5:8786")
    try:
        reply = asyncio.run(asyncio.wait_for(identity(), left))
    except (OSError, asyncio.TimeoutError, TimeoutError) as exc:  # refused, timed out, unresolvable host
        why = str(exc).splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise EndoNavError(unreachable.format(why)) from None
    except Exception as exc:  # noqa: BLE001 - a server that is not Dask's: its reply does not parse
        # (an HTTP server's first bytes read as a Dask frame length ask for exabytes: MemoryError)
        raise EndoNavError(not_dask.format(f"its reply could not be read: {type(exc).__name__}")) from None
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise EndoNavError(not_dask.format(f"it says it is a {reply.get('type')!r}" if isinstance(reply, dict)
                                           else "its reply is not a Dask message"))
    return reply


def _settings(scope: str, sides, arm: str, config: ExamConfig, protocol: Protocol) -> dict:
    cfg = dataclasses.asdict(config)
    if not cfg.get("planning_margin_mm"):  # the default: studies from before the field compare equal
        cfg.pop("planning_margin_mm", None)
    return {"scope": scope, "sides": list(sides), "arm": arm, "config": cfg, "protocol": protocol.to_json()}


def _differences(a: dict, b: dict) -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            if isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
                out += [f"{k}.{d}" for d in _differences(a[k], b[k])]
            else:
                out.append(k)
    return out


def check_cohort_out(out, settings: dict, option: str = "--out") -> dict | None:
    """Check that a study with these settings may be written in ``out``; returns its earlier ``cohort.json``.

    ``out`` may be new, empty, or hold a study with the same settings (it is continued,
    also with more heads); anything else is refused.

    Raises
    ------
    EndoNavError
    """
    from endonav.outputs import check_output_dir

    out = check_output_dir(Path(out).expanduser(), option)
    path = out / STATE_FILE
    if not path.exists():
        if out.is_dir():
            others = sorted(p.name for p in out.iterdir() if p.name not in (TABLE_FILE, LOG_FILE, HEADS_DIR)
                            and p.name not in ("trials", "robustness.json") and not p.name.startswith("heads-robust-"))
            if others:
                shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
                raise EndoNavError(f"{option} {out} is not empty ({shown}) and holds no cohort study ({STATE_FILE}); "
                                   f"choose a new or empty {option}")
        return None
    try:
        earlier = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        raise EndoNavError(f"{path} cannot be read as a cohort study; choose a new {option}") from None
    if not isinstance(earlier, dict) or earlier.get("format") != FORMAT or not isinstance(earlier.get("settings"), dict):
        raise EndoNavError(f"{path} is not an endonav cohort study; choose a new {option}")
    diff = _differences(earlier["settings"], settings)
    if diff:
        raise EndoNavError(f"{option} {out} holds a study with other settings ({', '.join(diff[:4])}{', ...' if len(diff) > 4 else ''} differ{'s' if len(diff) == 1 else ''}); "
                           f"use the same settings to continue it, or choose another {option}")
    return earlier


def check_workers(workers) -> int | None:
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise EndoNavError(f"--workers must be a whole number >= 1, got {workers!r}")
    return workers


# ----------------------------------------------------------------- the study
def _outcome(head: HeadEntry, head_dir: str, scope: str, trial: int, sides, result: dict) -> HeadOutcome:
    if "error" in result:
        return HeadOutcome(head, "error", [_error_row(head, head_dir, scope, trial, result["error"])], result["error"],
                           result.get("traceback"), elapsed_s=result.get("elapsed_s"), worker=result.get("worker"),
                           warnings=list(result.get("warnings") or []))
    rows = exam_rows(result["state"], head, head_dir, scope, trial, sides)
    return HeadOutcome(head, "done", rows, reused=bool(result.get("reused")), elapsed_s=result.get("elapsed_s"),
                       worker=result.get("worker"), warnings=list(result.get("warnings") or []))


def run_cohort(heads: list[HeadEntry], out, *, scheduler: str | None = None, workers: int | None = None,
               scope: str = "4.0/0", sides=("left", "right"), upper_bound: bool = True,
               config: ExamConfig | None = None, protocol: Protocol | None = None, arm: str = "auto",
               progress: Callable[[int, int, HeadOutcome | None], None] | None = None,
               connect_timeout_s: float = 5.0, trial: int = 0,
               warn: Callable[[str], None] | None = None) -> CohortResult:
    """Examine every head of a study on Dask distributed; see the module docstring.

    Parameters
    ----------
    heads : list of HeadEntry
        From :func:`endonav.study.spec.parse_heads`.
    out : str or Path
        The study's folder (new, empty, or an earlier study with the same settings: continued).
    scheduler : str, optional
        Address of a running Dask scheduler; default a local cluster of ``workers`` processes.
    workers : int, optional
        Worker processes of the local cluster (default the number of CPUs, at most one per head to run).
    scope : str
        ``--scope`` spec.
    sides : sequence of str
        Nostrils to examine (a manifest's ``sides`` overrides them per head).
    upper_bound : bool
        Compute the visibility upper bound (ignored when ``config`` is given).
    config : ExamConfig, optional
        The examination's settings (default ``ExamConfig(upper_bound=upper_bound)``).
    protocol : Protocol, optional
        Default the built-in three-pass examination.
    arm : str
        See :class:`~endonav.exam.run.Examination`.
    progress : callable(done, total, outcome), optional
        Called once before the first task (outcome None) and as each task ends.
    connect_timeout_s : float
        Bound on connecting to ``scheduler``.
    trial : int
        The ``trial`` column (0: nominal).
    warn : callable(str), optional
        Receives warnings (default ``warning: ...`` lines on stderr).

    Returns
    -------
    CohortResult

    Raises
    ------
    EndoNavError
        Bad settings, an output folder that cannot take this study, an unreachable scheduler:
        all before any work. A head that fails is recorded (status ``error``), not raised.
    """
    from endonav.endoscope.catalogue import catalogue_scope
    from endonav.exam.protocol import load_protocol
    from endonav.robot.model import arm_for

    if not heads:
        raise EndoNavError("the study names no heads")
    if len({h.name.lower() for h in heads}) != len(heads):
        raise EndoNavError("two heads of the study have the same folder name (see endonav.study.spec.parse_heads)")
    spec = catalogue_scope(scope, "--scope").spec
    sides = parse_sides(",".join(sides) if not isinstance(sides, str) else sides)
    workers = check_workers(workers)
    if scheduler is not None and workers is not None:
        raise EndoNavError("--workers sets the size of the local cluster; with --scheduler the cluster's own "
                           "workers run the study (leave --workers out)")
    arm_for(arm, catalogue_scope(scope, "--scope").optics_deg)  # a bad arm before any work
    config = config or ExamConfig(upper_bound=upper_bound)
    protocol = protocol or load_protocol()
    settings = _settings(spec, sides, arm, config, protocol)
    out = Path(out).expanduser()
    earlier = check_cohort_out(out, settings)
    identity = check_scheduler(scheduler, connect_timeout_s) if scheduler is not None else None

    out.mkdir(parents=True, exist_ok=True)
    (out / HEADS_DIR).mkdir(exist_ok=True)
    log_file = str((out / LOG_FILE).resolve())
    known = dict((earlier or {}).get("heads") or {})
    order = {h.name: i for i, h in enumerate(heads)}
    outcomes: dict[str, HeadOutcome] = {}
    tasks: list[CohortTask] = []
    for h in heads:
        head_dir = f"{HEADS_DIR}/{h.name}"
        h_sides = h.sides or sides
        state = finished_exam(out / head_dir, h, h_sides, protocol)
        if state is not None:  # finished by an earlier run: never redone
            outcomes[h.name] = HeadOutcome(h, "done", exam_rows(state, h, head_dir, spec, trial, h_sides),
                                           reused=True)
        else:
            tasks.append(CohortTask(h, str((out / head_dir).resolve()), sides, spec, config, protocol, arm, trial,
                                    log_file))

    kept = _kept_rows(out, {h.head for h in heads})

    def save() -> None:
        done = sorted(outcomes.values(), key=lambda o: order.get(o.head.name, len(order)))
        rows = [r for o in done for r in o.rows]
        # heads of an earlier run of this study that this one does not name are kept in the table
        write_table(rows + kept, out / TABLE_FILE)
        per_head = {k: v for k, v in known.items() if k not in order}
        for h in heads:
            o = outcomes.get(h.name)
            was = known.get(h.name) if isinstance(known.get(h.name), dict) else {}
            if o is not None and o.reused and was.get("state") == "done":  # examined by an earlier run: its record
                per_head[h.name] = {**was, "reused": True}
                continue
            per_head[h.name] = {"head": h.head, "dir": f"{HEADS_DIR}/{h.name}", "labelmap": h.labelmap,
                                "sides": list(h.sides or sides),
                                "state": o.status if o else "pending",
                                **({"error": o.error} if o and o.error else {}),
                                **({"traceback": o.traceback} if o and o.traceback else {}),
                                **({"elapsed_s": round(o.elapsed_s, 2)} if o and o.elapsed_s is not None else {}),
                                **({"worker": o.worker} if o and o.worker else {}),
                                **({"warnings": o.warnings} if o and o.warnings else {})}
        counts = {s: sum(1 for v in per_head.values() if v["state"] == s) for s in ("done", "error", "pending")}
        _write_json(out / STATE_FILE, {
            "format": FORMAT, "version": 1, "settings": settings,
            "cluster": {"scheduler": scheduler} if scheduler else {"local_workers": n_workers},
            "updated": _dt.datetime.now().isoformat(timespec="seconds"), "counts": counts, "heads": per_head})

    total = len(tasks)
    n_workers = None if scheduler else (workers or max(1, min(os.cpu_count() or 1, total))) if total else 0
    save()
    if progress:
        progress(0, total, None)
    if not tasks:
        return CohortResult(out, [outcomes[h.name] for h in heads], 0)

    from distributed import as_completed

    with cluster_client(scheduler, n_workers, connect_timeout_s, identity, warn) as client:
        stamp = f"{os.getpid()}-{time.time_ns()}"
        futures = {}
        for t in tasks:
            f = client.submit(examine_head, t, key=f"endonav-cohort-{t.head.name}-t{t.trial}-{stamp}", pure=False,
                              retries=0)
            futures[f] = t
        done_count = 0
        for fut in as_completed(list(futures), loop=client.loop):
            t = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 - the worker died too often, cannot unpickle, ...
                msg = str(exc).splitlines()[0] if str(exc).strip() else ""
                result = {"error": f"{type(exc).__name__}: {msg}".rstrip(": "),
                          "traceback": "".join(traceback.format_exception(exc))}
            o = _outcome(t.head, f"{HEADS_DIR}/{t.head.name}", spec, trial, t.head.sides or sides, result)
            outcomes[t.head.name] = o
            save()
            done_count += 1
            if progress:
                progress(done_count, total, o)
    return CohortResult(out, [outcomes[h.name] for h in heads if h.name in outcomes], total)


@contextlib.contextmanager
def cluster_client(scheduler: str | None, n_workers: int | None, connect_timeout_s: float = 5.0,
                   identity: dict | None = None, warn: Callable[[str], None] | None = None):
    """A Dask client: on a new LocalCluster of ``n_workers`` processes, or on the cluster at ``scheduler``."""
    import logging

    from distributed import Client, LocalCluster

    cluster = None
    logging.getLogger("distributed").setLevel(logging.ERROR)
    try:
        if scheduler is None:
            import dask

            # The examination is CPU-bound and holds the GIL: one thread per process. No memory
            # limit (a large head is not a leak) and no dashboard (no port to open).
            with dask.config.set({"logging.distributed": "error"}):
                cluster = LocalCluster(n_workers=n_workers, processes=True, threads_per_worker=1, memory_limit=0,
                                       dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(cluster, set_as_default=False)
        else:
            if identity and not identity.get("n_workers"):
                (warn or _warn)(f"the scheduler at {scheduler} has no workers yet; the tasks wait for them")
            client = Client(scheduler, timeout=max(10.0, 2 * connect_timeout_s), set_as_default=False)
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _warn(msg: str) -> None:
    import sys

    print(f"warning: {msg}", file=sys.stderr)


def _kept_rows(out: Path, named: set[str]) -> list[dict]:
    """Rows of the table already in ``out`` for heads this run does not name (a study continued with fewer)."""
    path = out / TABLE_FILE
    if not path.is_file():
        return []
    try:
        rows = read_table(out)
    except Exception:  # noqa: BLE001 - an unreadable table is rewritten from the examinations
        return []
    # and the rows of robustness trials (rebuilt from their files by endonav.study.trials)
    return [r for r in rows if r.get("head") not in named or (r.get("trial") or 0) > 0 or r.get("robust")]
