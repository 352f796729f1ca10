"""CLI commands of the study stage: ``cohort``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from endonav.endoscope.catalogue import scope_option


def _n(k: int, word: str) -> str:
    return f"{k} {word}{'' if k == 1 else 's'}"


def run_cohort_cli(heads: str, out: Path, scheduler: Optional[str], workers: Optional[int], scope: str, sides: str,
                   upper_bound: bool, arm: str = "auto"):
    """The body of ``endonav cohort``: check everything, then run the study under a progress bar.

    Returns
    -------
    CohortResult
    """
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from endonav.study.cohort import run_cohort
    from endonav.study.spec import parse_heads, parse_sides

    entries = parse_heads(heads)
    side_list = parse_sides(sides)
    console = Console(stderr=True)
    # The bar starts once every check has passed (the first progress call): a mistake is one line, no bar.
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TextColumn("ETA"), TimeRemainingColumn(), console=console, transient=False)
    task = bar.add_task("cohort", total=None, visible=False)

    def progress(done: int, total: int, outcome) -> None:
        if outcome is None:
            earlier = len(entries) - total
            note = f" ({earlier} finished by an earlier run)" if earlier else ""
            bar.console.print(f"cohort of {_n(len(entries), 'head')}: {total} to examine{note}", markup=False,
                              highlight=False)
            bar.update(task, total=total, completed=0, visible=total > 0, description="examining")
            bar.start()
            return
        name = outcome.head.name
        if outcome.status == "error":
            line = f"  {name}: error: {outcome.error}"
        else:
            n = len(outcome.rows)
            ok = sum(1 for r in outcome.rows if r["status"] == "done")
            took = f" in {outcome.elapsed_s:.0f} s" if outcome.elapsed_s is not None else ""
            line = f"  {name}: {ok}/{n} passes done{took}"
        bar.console.print(line, markup=False, highlight=False)
        for w in outcome.warnings:
            bar.console.print(f"warning: {name}: {w}", markup=False, highlight=False, soft_wrap=True)
        bar.update(task, completed=done, description=name[:40])

    def warn(msg: str) -> None:
        bar.console.print(f"warning: {msg}", markup=False, highlight=False, soft_wrap=True)

    try:
        return run_cohort(entries, out, scheduler=scheduler, workers=workers, scope=scope, sides=side_list,
                          upper_bound=upper_bound, arm=arm, progress=progress, warn=warn)
    finally:
        if bar.live.is_started:
            bar.stop()


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""

    @app.command()
    def cohort(
        heads: str = typer.Option(..., "--heads", metavar="SPEC", help="phantom:SEEDS (phantom:0-99, "
                                  "phantom:1,4,7-9), a folder of head folders, or a CSV manifest (columns head, "
                                  "optional labelmap, optional sides)."),
        out: Path = typer.Option(..., "--out", help="Study folder: cohort.parquet, cohort.json, heads/<name>/ "
                                 "(an earlier study there with the same settings is continued)."),
        scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="ADDRESS", help="A running Dask "
                                                "scheduler (tcp://host:8786); default a local cluster."),
        workers: Optional[int] = typer.Option(None, "--workers", metavar="N", help="Worker processes of the "
                                              "local cluster (default: the number of CPUs)."),
        scope: str = scope_option(),
        sides: str = typer.Option("left,right", "--sides", help="Nostrils to examine: left, right or left,right."),
        no_upper_bound: bool = typer.Option(False, "--no-upper-bound", help="Skip the visibility upper bound."),
        arm: str = typer.Option("auto", "--arm", help="Robot: panda, panda+roll or auto (see endonav exam)."),
    ) -> None:
        """Examine a cohort of heads on Dask distributed: one resumable examination per head, one table.

        Finished heads are never examined again (run the same command to continue an interrupted study).
        Exits with 1 when a head could not be examined (each named on stderr; the study goes on without it).
        """
        import sys

        try:
            result = run_cohort_cli(heads, out, scheduler, workers, scope, sides, not no_upper_bound, arm)
        except KeyboardInterrupt:
            print(f"error: interrupted; what finished is in {out}; run the same command to continue",
                  file=sys.stderr)
            raise typer.Exit(130) from None
        rows = result.rows
        done = sum(1 for r in rows if r["status"] == "done")
        passes = sum(1 for r in rows if r["status"] != "error")
        reused = sum(1 for o in result.outcomes if o.reused)
        print(f"{_n(len(result.outcomes), 'head')} ({result.submitted} examined now, {reused} earlier), "
              f"{_n(len(result.errors), 'error')}; {done}/{passes} passes done; "
              f"table: {result.out / 'cohort.parquet'}")
        for o in result.errors:
            print(f"error: head {o.head.head} ({o.head.name}): {o.error}", file=sys.stderr)
        if result.errors:
            raise typer.Exit(1)
