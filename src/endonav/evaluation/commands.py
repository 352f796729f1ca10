"""CLI commands of the evaluation stage: ``compare`` and ``import-tracked``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from endonav.errors import EndoNavError


def compare_exams(dir_a: Path, dir_b: Path) -> dict:
    """Agreement of examination B against reference A, per side (``{side: Agreement.to_json()}``).

    Both must be evaluated on the same surface samples (the same head and
    sampling), which is checked.
    """
    import numpy as np

    from endonav.anatomy.ontology import parse_structure_key
    from endonav.evaluation.agreement import agreement
    from endonav.exam.reporting import coverage_maps, read_exam

    ea, eb = read_exam(dir_a), read_exam(dir_b)
    ma, mb = coverage_maps(dir_a, ea), coverage_maps(dir_b, eb)
    sides = [s for s in ma if s in mb]
    if not sides:
        raise EndoNavError(f"{dir_a} and {dir_b} share no examined side with coverage maps")
    out = {}
    for side in sides:
        a, b = ma[side], mb[side]
        same = (len(a.samples) == len(b.samples) and a.samples.keys == b.samples.keys
                and np.allclose(a.samples.points_mm, b.samples.points_mm, atol=1e-4))
        if not same:
            raise EndoNavError(f"{side} side: the two examinations were evaluated on different surface samples; "
                               "expected examinations of the same head with the same sample spacing")
        ag = agreement(a.samples, a.observed, b.observed).to_json()
        ag["iou"] = {parse_structure_key(k)[0]: v for k, v in ag["iou"].items()}
        ag["recall"] = {parse_structure_key(k)[0]: v for k, v in ag["recall"].items()}
        out[side] = ag
    return out


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the endonav CLI."""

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
        from endonav.exam.tracked_exam import check_tracked_out, write_tracked_exam

        if side not in ("left", "right"):
            raise EndoNavError(f"--side {side!r}: expected left or right")
        if fps <= 0:
            raise EndoNavError(f"--fps must be > 0, got {fps:g}")
        check_tracked_out(out, "--out")  # before loading the head and registering
        anatomy = load_head_for_cli(head)
        state = write_tracked_exam(anatomy, head, side, out, poses, hand_eye, fiducials, points, fps)
        cov = state["sides"][side]["coverage"]
        print(f"wrote {out / 'exam.json'}: " + ", ".join(f"{k} {v:.0f}%" for k, v in cov.items()))
