"""CLI commands of the study stage: ``cohort``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from endonav.endoscope.catalogue import scope_option


def _n(k: int, word: str) -> str:
    return f"{k} {word}{'' if k == 1 else 's'}"


def run_cohort_cli(heads: str, out: Path, scheduler: str | None, workers: int | None, scope: str, sides: str,
                   upper_bound: bool, arm: str = "auto", trial_settings=None, n_trials: int | None = None):
    """The body of ``endonav cohort``: check everything, then run the study under a progress bar.

    With ``trial_settings`` (:func:`endonav.study.trials.check_trial_options`), the robustness trials
    follow the examinations (:func:`endonav.study.trials.run_trials`) under a second bar.

    Returns
    -------
    CohortResult, or (CohortResult, TrialsResult) with trials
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
        result = run_cohort(entries, out, scheduler=scheduler, workers=workers, scope=scope, sides=side_list,
                            upper_bound=upper_bound, arm=arm, progress=progress, warn=warn)
    finally:
        if bar.live.is_started:
            bar.stop()
    if trial_settings is None:
        return result
    from endonav.exam.run import ExamConfig
    from endonav.study.trials import run_trials

    bar2 = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("ETA"), TimeRemainingColumn(), console=console, transient=False)
    task2 = bar2.add_task("trials", total=None, visible=False)

    def trial_progress(done: int, total: int, info) -> None:
        if info is None:
            what = f"{n_trials} trial{'s' if n_trials != 1 else ''} ({trial_settings.tag}"
            what += f", planning margin {trial_settings.margin_mm:g} mm)" if trial_settings.robust else ")"
            bar2.console.print(f"robustness: {what}: {total} head × side task{'s' if total != 1 else ''} to run",
                               markup=False, highlight=False)
            bar2.update(task2, total=total, completed=0, visible=total > 0, description="trials")
            bar2.start()
            return
        t = info["task"]
        line = f"  {t.head.name} {t.side}: " + (f"error: {info['error']}" if "error" in info else
                                               f"{len(info.get('done') or [])} trials in {info['elapsed_s']:.0f} s")
        bar2.console.print(line, markup=False, highlight=False)
        bar2.update(task2, completed=done, description=f"{t.head.name} {t.side}"[:40])

    try:
        trials = run_trials(entries, out, trial_settings, n_trials, scheduler=scheduler, workers=workers, scope=scope,
                            sides=side_list, config=ExamConfig(upper_bound=upper_bound), arm=arm,
                            progress=trial_progress, warn=warn)
    finally:
        if bar2.live.is_started:
            bar2.stop()
    return result, trials


def summary_table(groups: list[dict]):
    """The robustness summary as a rich table (one row per trial setting)."""
    from rich.table import Table

    table = Table(title="robustness trials (per head × trial; plan made on the nominal anatomy)")
    for col in ("σ reg mm", "σ cal mm", "cong.", "plan", "trials", "P(hard)", "P(bone)", "P(ind>lim)", "P(stop)",
                "indent. q50/q99/max mm", "cov. lost pp", "robust cost pp"):
        table.add_column(col, justify="right")

    def f(v, fmt="{:.2f}"):
        return "–" if v is None else fmt.format(v)

    for g in groups:
        ind = g["max_indentation_mm"]
        plan = f"robust +{g['planning_margin_mm']:g}" if g["robust"] else "nominal"
        table.add_row(f(g["sigma_registration_mm"], "{:g}"), f(g["sigma_calibration_mm"], "{:g}"),
                      f(g["congestion_change"], "{:g}"), plan, str(g["trials"]), f(g["p_hard_violation"]),
                      f(g["p_bone_contact"]), f(g["p_indentation_over_limit"]), f(g["p_monitor_stop"]),
                      f"{f(ind['q50'])}/{f(ind['q99'])}/{f(ind['max'])}", f(g["coverage_lost_pp"]["mean"], "{:.1f}"),
                      f(g["robust_coverage_cost_pp"], "{:.1f}"))
    return table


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
        no_upper_bound: bool = typer.Option(
            False, "--no-upper-bound",
            help="Do not record the visibility upper bound (its search still runs: the dense views come from it)."),
        arm: str = typer.Option("auto", "--arm", help="Robot: panda, panda+roll or auto (see endonav exam)."),
        trials: Optional[int] = typer.Option(None, "--trials", metavar="K", help="Robustness trials per head: the "
                                             "plan executed in K perturbed true patients (see the errors below)."),
        registration_mm: Optional[float] = typer.Option(None, "--registration-mm", metavar="SIGMA",
                                                        help="Rigid registration error: RMS TRE over the nasal "
                                                        "cavity, mm."),
        calibration_mm: Optional[float] = typer.Option(None, "--calibration-mm", metavar="SIGMA",
                                                       help="Robot base and hand-eye calibration error: RMS tip "
                                                       "position error, mm."),
        congestion_change: Optional[float] = typer.Option(None, "--congestion-change", metavar="X",
                                                          help="The true patient's mucosa congested by X (0-1) "
                                                          "above the decongested plan."),
        robust: bool = typer.Option(False, "--robust", help="Plan with margins widened from the errors "
                                    "(heads-robust-*/), then run the trials on that plan."),
    ) -> None:
        """Examine a cohort of heads on Dask distributed: one resumable examination per head, one table.

        Finished heads are never examined again (run the same command to continue an interrupted study).
        Exits with 1 when a head could not be examined (each named on stderr; the study goes on without it).
        """
        import sys

        from endonav.study.trials import check_trial_options

        settings = check_trial_options(trials, registration_mm, calibration_mm, congestion_change, robust)
        trial_result = None
        try:
            result = run_cohort_cli(heads, out, scheduler, workers, scope, sides, not no_upper_bound, arm,
                                    settings, trials)
            if settings is not None:
                result, trial_result = result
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
        if trial_result is not None:
            from rich.console import Console

            Console(width=160).print(summary_table(trial_result.summary))
            print(f"{trial_result.trials_run} trials run now ({trial_result.submitted} head × side tasks, "
                  f"{trial_result.exams_run} robust examinations), {_n(len(trial_result.errors), 'error')}; "
                  f"summary: {result.out / 'robustness.json'}")
            for name, side, err in trial_result.errors:
                print(f"error: trials of {name} ({side}): {err}", file=sys.stderr)
        if result.errors or (trial_result is not None and trial_result.errors):
            raise typer.Exit(1)
