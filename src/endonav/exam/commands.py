"""CLI commands of the examination stage: ``exam``, ``report``, ``demo`` (the main job), ``compare``,
``import-tracked``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from endonav.endoscope.catalogue import scope_option
from endonav.errors import EndoNavError


def _sides(text: str) -> tuple[str, ...]:
    sides = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in sides if s not in ("left", "right")]
    if not sides or bad:
        raise EndoNavError(f"--sides {text!r}: expected left, right or left,right")
    return sides


def cli_config(upper_bound: bool = True, view_search: str = "bound"):
    """The :class:`~endonav.exam.run.ExamConfig` of ``endonav exam`` and ``endonav demo``."""
    from endonav.exam.run import ExamConfig

    return ExamConfig(upper_bound=upper_bound, view_search=view_search)


def run_exam_cli(head: str, out: Path, sides: str, protocol: Optional[Path], scope: float, resume: bool,
                 labelmap: Optional[str] = None, upper_bound: bool = True, fresh: bool = False,
                 arm: str = "auto", view_search: str = "bound") -> dict:
    """The body of ``endonav exam`` (also used by ``endonav demo``).

    Everything the user gave is checked before the head is loaded: the sides,
    the protocol, the optics, and that ``out`` may take this examination
    (writable; ``resume`` or ``fresh`` when it already holds one). A pass that
    cannot be served is recorded and the run goes on; the caller reports the
    passes left undone with :func:`exit_for_undone`.
    """
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from endonav.anatomy.commands import load_head_for_cli
    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.exam.protocol import load_protocol
    from endonav.exam.reporting import draw_pictures, make_report
    from endonav.exam.run import Examination, check_exam_out, check_view_search

    side_list = _sides(sides)
    endoscope = scope_from_spec(scope, "--scope")
    check_view_search(view_search, "--view-search")
    from endonav.robot.model import arm_for

    arm_for(arm, endoscope.optics_deg)  # a bad --arm before any work
    proto = load_protocol(protocol)
    check_exam_out(out, resume, fresh, head=head, protocol=proto)
    anatomy = load_head_for_cli(head, labelmap)
    console = Console(stderr=True)
    steps = len(side_list) * (len(proto.passes) + (1 if upper_bound else 0))
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=console, transient=False) as bar:
        task = bar.add_task("examination", total=steps)

        def say(msg: str) -> None:
            bar.console.print(f"  {msg}", markup=False, highlight=False)
            bar.update(task, description=msg[:60])
            # a pass ends done, refused or failed (or was recorded by an earlier run): one step each
            if (": done" in msg or ": refused (" in msg or ": failed (" in msg or "already " in msg
                    or msg.endswith("(dense feasible poses)")):
                bar.advance(task)

        def warn(msg: str) -> None:
            bar.console.print(f"warning: {msg}", markup=False, highlight=False, soft_wrap=True)

        config = cli_config(upper_bound, view_search)
        exam = Examination(anatomy, head, out, side_list, proto, endoscope, config, say, warn=warn, arm=arm)
        pictures = {}

        def draw():  # while the last side's upper bound is computed: the pictures need the passes only
            bar.update(task, description="drawing the report's pictures")
            pictures.update(draw_pictures(out, anatomy))

        state = exam.run(resume=resume, fresh=fresh, meanwhile=draw)
        bar.update(task, completed=steps, description="writing the report")
        md, html = make_report(out, anatomy, pictures=pictures or None)
    return state


def _print_summary(state: dict, out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    from endonav.evaluation.report import (
        arm_rows,
        contact_rows,
        coverage_rows,
        passes_rows,
        timing_rows,
        undone_summary,
    )

    console = Console(width=140)
    for title, (header, rows) in (("Passes", passes_rows(state)),
                                  ("Coverage by structure (%)", coverage_rows(state)),
                                  ("Planning and execution", timing_rows(state)),
                                  ("Contact during execution", contact_rows(state)),
                                  ("The arm", arm_rows(state))):
        t = Table(title=title)
        for h in header:
            t.add_column(h)
        for r in rows:
            t.add_row(*r)
        console.print(t)
    note = undone_summary(state)
    console.print(f"{note + ' ' if note else ''}results: {out / 'exam.json'}; report: {out / 'report.html'}",
                  markup=False, highlight=False)


def exit_for_undone(state: dict) -> None:
    """Name each pass left undone, and each command a done pass went without, on stderr (one ``error:``
    line each) and exit with 1; nothing when every pass was done with every command it could name.

    Exit code 1, not 2: the run completed and its results are written; what is
    missing is the anatomy's, the scope's or the robot's limit, not a mistake in the options.

    Raises
    ------
    typer.Exit
        Code 1 when any pass was refused or failed, or went without a command it could name.
    """
    import sys

    from endonav.exam.state import commands_left_out, left_undone

    undone, partial = left_undone(state), commands_left_out(state)
    for side, k, p in undone:
        print(f"error: {side} pass {k} ({p['name']}) {p.get('status')} at {p.get('stage') or 'an unknown stage'}: "
              f"{p.get('reason') or 'no reason recorded'}", file=sys.stderr)
    for side, k, p, d in partial:
        print(f"error: {side} pass {k} ({p['name']}) done without {d['command']!r} ({d['stage']}): {d['reason']}",
              file=sys.stderr)
    if undone or partial:
        raise typer.Exit(1)


def demo_settings_changed(earlier: Path, scope: str) -> str:
    """How the demo run in ``earlier`` (an ``exam.json``) was set up otherwise than this one, or ``""``."""
    from endonav.anatomy.contact import DEFAULT_SAFETY
    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.exam.run import changed_settings, exam_settings
    from endonav.robot.model import arm_for

    endoscope = scope_from_spec(scope, "--scope")
    now = exam_settings(endoscope, cli_config(), DEFAULT_SAFETY, arm_for("auto", endoscope.optics_deg))
    try:
        state = json.loads(earlier.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return "cannot be read"
    if not isinstance(state, dict):
        return "cannot be read"
    changed = changed_settings(state, now)
    return "; ".join(changed[:2]) + (f" and {len(changed) - 2} more" if len(changed) > 2 else "")


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""

    @app.command()
    def exam(
        head: str = typer.Option("demo", "--head", help="demo, phantom:SEED, a head directory or a label volume."),
        out: Path = typer.Option(..., "--out", help="Examination directory to write (exam.json, report, ...)."),
        sides: str = typer.Option("left,right", "--sides", help="Nostrils to examine: left, right or left,right."),
        protocol: Optional[Path] = typer.Option(None, "--protocol", help="Protocol YAML/JSON (default: built-in "
                                                "three-pass examination)."),
        scope: str = scope_option(),
        resume: bool = typer.Option(False, "--resume", help="Continue the examination in --out (finished passes "
                                    "are kept)."),
        fresh: bool = typer.Option(False, "--fresh", help="Replace the examination in --out (removes the files "
                                   "it wrote, nothing else)."),
        labelmap: Optional[str] = typer.Option(None, "--labelmap", help="Label map for a label-volume --head."),
        no_upper_bound: bool = typer.Option(
            False, "--no-upper-bound",
            help="Do not record the visibility upper bound (its search still runs: the dense views come from it)."),
        json_out: bool = typer.Option(False, "--json", help="Print exam.json instead of tables."),
        arm: str = typer.Option("auto", "--arm", help="Robot: panda (bare arm), panda+roll (with a motorized "
                                "scope-roll adapter on the flange) or auto (the adapter for angled optics)."),
        view_search: str = typer.Option(
            "bound", "--view-search",
            help="Where the dense views come from: bound (the upper bound's own search: the views the bound "
                 "counts, 15-30 s per side) or light (a lighter search of their own, 4-7 s per side, fewer)."),
    ) -> None:
        """Run the structured three-pass examination: interpret, plan, execute, evaluate, report.

        A pass the head, scope or robot cannot serve is recorded as refused or failed and the
        examination goes on; the exit code is then 1 (0: every pass done, 2: a mistake in the options).
        """
        state = run_exam_cli(head, out, sides, protocol, scope, resume, labelmap, not no_upper_bound, fresh, arm,
                             view_search)
        if json_out:
            print(json.dumps(state, indent=1))
        else:
            _print_summary(state, out)
        exit_for_undone(state)

    @app.command()
    def report(
        exam_dir: Path = typer.Argument(..., help="Examination directory (with exam.json)."),
        head: Optional[str] = typer.Option(None, "--head", help="Head for the trajectory pictures (default: the "
                                           "one in exam.json)."),
    ) -> None:
        """(Re)write report.md and report.html of an examination directory."""
        from endonav.anatomy.commands import load_head_for_cli
        from endonav.exam.reporting import make_report, read_exam
        from endonav.outputs import check_output_dir

        state = read_exam(exam_dir)
        check_output_dir(exam_dir, "EXAM_DIR")  # the report is written there
        anatomy = load_head_for_cli(head or state["head"])
        md, html = make_report(exam_dir, anatomy)
        print(f"wrote {md} and {html}")

    @app.command()
    def demo(
        out: Path = typer.Option(Path("out/demo"), "--out", help="Where to write the demo head and examination."),
        resume: bool = typer.Option(True, "--resume/--fresh", help="Reuse finished passes of an earlier demo run."),
        scope: str = typer.Option("2.7/0", "--scope", help="Scope (catalogue DIAMETER/ANGLE). Default 2.7/0: the "
                                  "standard scope that fits the demo head's realistic passages (docs/results.md)."),
    ) -> None:
        """The main job on the built-in demo head: write the head and its picture, examine both sides, report.

        Exits with 1, naming them, when passes were left undone (0 when every pass was done).
        """
        from endonav.endoscope.catalogue import scope_from_spec

        scope_from_spec(scope, "--scope")  # a bad spec before any work
        from endonav.anatomy.commands import load_head_for_cli
        from endonav.anatomy.headdir import check_head_out, save_head
        from endonav.anatomy.render import render_anatomy
        from endonav.outputs import check_output_dir

        check_output_dir(out, "--out")
        check_head_out(out / "head", "--out")
        anatomy = load_head_for_cli("demo")
        save_head(anatomy, out / "head")
        render_anatomy(anatomy, out / "head" / "anatomy.png")
        print(f"demo head: {out / 'head'} (picture {out / 'head' / 'anatomy.png'})")
        earlier = out / "exam" / "exam.json"
        fresh = not resume
        if resume and earlier.is_file():
            try:
                examined = json.loads(earlier.read_text()).get("anatomy")
            except (ValueError, UnicodeDecodeError, AttributeError):
                examined = None
            if examined != anatomy.fingerprint:  # an older phantom's run: its passes say nothing of this head
                print(f"the earlier run in {earlier.parent} examined another version of the demo head (or cannot be "
                      "read); starting over")
                resume, fresh = False, True
            else:  # or one planned with other settings (an earlier version's, or another --scope)
                changed = demo_settings_changed(earlier, scope)
                if changed:
                    print(f"the earlier run in {earlier.parent} was made with other settings ({changed}); "
                          "starting over")
                    resume, fresh = False, True
        state = run_exam_cli("demo", out / "exam", "left,right", None, scope, resume, fresh=fresh)
        _print_summary(state, out / "exam")
        exit_for_undone(state)

    @app.command()
    def compare(
        dir_a: Path = typer.Argument(..., help="Reference examination directory (e.g. a surgeon's)."),
        dir_b: Path = typer.Argument(..., help="Examination to compare against it (e.g. EndoNav's)."),
        json_out: bool = typer.Option(False, "--json", help="Print JSON."),
        report: bool = typer.Option(False, "--report", help="Add the agreement tables to DIR_B's report."),
    ) -> None:
        """IoU and recall per structure between two examinations of the same head (paper, Table I)."""
        if report:
            from endonav.outputs import check_output_dir

            check_output_dir(dir_b, "DIR_B")  # --report writes there: say so before the comparison
        from endonav.exam.compare import compare_exams

        result = compare_exams(dir_a, dir_b)
        if report:
            from endonav.anatomy.commands import load_head_for_cli
            from endonav.exam.reporting import make_report, read_exam

            make_report(dir_b, load_head_for_cli(read_exam(dir_b)["head"]), agreements=result)
        if json_out:
            print(json.dumps(result, indent=1))
            return
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"{dir_b} against {dir_a} (%)")
        for h in ("Structure", "Side", "IoU", "Recall"):
            t.add_column(h)
        for side, ag in result.items():
            for k, v in ag["iou"].items():
                rec = ag["recall"].get(k)
                t.add_row(k, side, f"{v:.1f}", "–" if rec is None else f"{rec:.1f}")
            m = ag["macro"]
            t.add_row("macro mean ± SD", side, f"{m['iou_mean']:.1f} ± {m['iou_sd']:.1f}",
                      f"{m['recall_mean']:.1f} ± {m['recall_sd']:.1f}")
        Console(width=100).print(t)

    @app.command("import-tracked")
    def import_tracked_cmd(
        poses: Path = typer.Option(..., "--poses", help="Marker poses CSV: time_s,x_mm,y_mm,z_mm,qw,qx,qy,qz."),
        hand_eye: Path = typer.Option(..., "--hand-eye", help="Marker→camera 4×4 JSON (mm)."),
        fiducials: Path = typer.Option(..., "--fiducials", help='JSON {"tracker_mm": [...], "ct_mm": [...]}.'),
        side: str = typer.Option(..., "--side", help="Nostril the examination went through."),
        out: Path = typer.Option(..., "--out", help="Examination directory to write."),
        head: str = typer.Option("demo", "--head", help="The anatomy (CT) the examination is registered to."),
        points: Optional[Path] = typer.Option(None, "--points", help="Observed point cloud in the tracker frame "
                                              "(.npy or CSV) for ICP refinement."),
        fps: float = typer.Option(2.0, "--fps", help="Poses per second used for coverage."),
    ) -> None:
        """Register a tracked manual examination to the anatomy and evaluate its coverage (for compare)."""
        from endonav.anatomy.commands import load_head_for_cli
        from endonav.anatomy.ontology import check_side
        from endonav.exam.tracked_exam import check_tracked_out, write_tracked_exam

        check_side(side, "--side")
        if fps <= 0:
            raise EndoNavError(f"--fps must be > 0, got {fps:g}")
        check_tracked_out(out, "--out")  # before loading the head and registering
        anatomy = load_head_for_cli(head)
        state = write_tracked_exam(anatomy, head, side, out, poses, hand_eye, fiducials, points, fps)
        cov = state["sides"][side]["coverage"]
        print(f"wrote {out / 'exam.json'}: " + ", ".join(f"{k} {v:.0f}%" for k, v in cov.items()))
