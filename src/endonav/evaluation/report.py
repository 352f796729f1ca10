"""Examination reports: ``report.md`` and a self-contained ``report.html``.

Tables follow the paper, after a list of the passes with their status
(done, or refused / failed and why): per-structure coverage by side (Table II style,
with soft coverage and the visibility upper bound), planning and execution
time per pass and side (Table III style), and agreement tables when a
reference examination is given (Table I style). Pictures are embedded in the
HTML as base64 PNG so the file can be mailed on its own.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

from endonav.anatomy.ontology import STRUCTURES

EVALUATED = ("nasal_cavity", "middle_turbinate", "middle_meatus", "inferior_turbinate", "eustachian_tube",
             "nasopharynx")
"""Structures the paper evaluates, in its table order."""


def _fmt(v, digits=1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def coverage_rows(exam: dict) -> tuple[list[str], list[list[str]]]:
    """Table II style rows: structure × (coverage, soft coverage, upper bound, coverage/bound) per side."""
    sides = [s for s in ("left", "right") if s in exam.get("sides", {})]
    header = ["Structure"]
    for s in sides:
        L = s[0].upper()
        header += [f"Cov. {L}", f"Soft {L}", f"Bound {L}", f"Cov./bound {L}"]
    rows = []
    for name in EVALUATED:
        row = [STRUCTURES[name].display]
        for s in sides:
            d = exam["sides"][s]
            cov = d.get("coverage", {}).get(name)
            soft = d.get("soft_coverage", {}).get(name)
            ub = d.get("upper_bound", {}).get(name)
            rel = 100.0 * cov / ub if cov is not None and ub else None
            row += [_fmt(cov), _fmt(soft), _fmt(ub), _fmt(rel)]
        rows.append(row)
    return header, rows


def passes_rows(exam: dict) -> tuple[list[str], list[list[str]]]:
    """Every recorded pass with its status and, for one left undone, where and why."""
    header = ["Side", "Pass", "Status", "Stage", "Reason"]
    rows = []
    for s, d in exam.get("sides", {}).items():
        for p in d.get("passes", []):
            status = p.get("status", "done")  # older records: every recorded pass was done
            reason = "–" if status == "done" else str(p.get("reason") or "–")
            left_out = [f"left out {d['command']!r}" + (f" ({d['stage']})" if d.get("stage") else "")
                        + f": {d['reason']}" for d in p.get("skipped_commands", [])]
            if left_out:  # done without the commands this head, scope or arm cannot serve
                reason = "; ".join(left_out if status == "done" else [reason, *left_out])
            rows.append([s, p["name"], status, "–" if status == "done" else str(p.get("stage") or "–"), reason])
    return header, rows


#: How the first note of a partial viewpoint begins: a structure no feasible pose sees enough of, inspected from
#: the pose that sees most of it (``ExamConfig.partial_visible_fraction``).
PARTIAL_VIEW = "a partial view"


def seen_in_part(state: dict) -> list[tuple[str, int, dict]]:
    """``(side, pass number, viewpoint record)`` of every partial viewpoint of a done pass, in order."""
    return [(side, k, v) for side, entry in state.get("sides", {}).items()
            for k, p in enumerate(entry.get("passes", []), start=1) if p.get("status", "done") == "done"
            for v in p.get("viewpoints", []) if str((v.get("notes") or [""])[0]).startswith(PARTIAL_VIEW)]


def undone_summary(exam: dict) -> str:
    """One sentence on what coverage counts: every pass done, or how many were left undone."""
    rows = passes_rows(exam)[1]
    undone = sum(r[2] != "done" for r in rows)
    # commands a done pass went without because head, scope or arm could not serve them
    n_left = sum(d.get("stage", "interpret") != "interpret" for side in exam.get("sides", {}).values()
                 for p in side.get("passes", []) if p.get("status", "done") == "done"
                 for d in p.get("skipped_commands", []))
    n_partial = len(seen_in_part(exam))  # structures no feasible pose sees enough of, inspected from the best one
    notes = ([f"{n_left} command{'s' if n_left > 1 else ''} left out"] if n_left else []) + \
        ([f"{n_partial} structure{'s' if n_partial > 1 else ''} seen only in part"] if n_partial else [])
    partly = f" ({'; '.join(notes)})" if notes else ""
    if not undone:
        if not rows:
            return ""
        return (f"The pass was done{partly}." if len(rows) == 1 else f"All {len(rows)} passes were done{partly}.")
    return (f"{undone} of {len(rows)} passes were left undone{partly}; "
            "coverage counts only what the robot executed.")


def timing_rows(exam: dict) -> tuple[list[str], list[list[str]]]:
    """Table III style rows: pass × side with planning and execution time, path length and the plan's margins.

    Under the tissue-aware safety model (``exam["safety"]``) the margins are the independent check's
    largest indentation, least hard clearance and peak force; otherwise the tip and shaft air clearances.
    """
    tissue = "safety" in exam
    margins = (["Max indentation (mm)", "Min hard clearance (mm)", "Peak force (N)"] if tissue
               else ["Min tip clearance (mm)", "Min shaft clearance (mm)"])
    header = ["Side", "Pass", "Planning (s)", "Execution (s)", "Path (mm)", "Safe", *margins,
              "Min face clearance (mm)"]
    keys = (("max_indentation_mm", 2), ("min_hard_clearance_mm", 2), ("peak_force_n", 2)) if tissue \
        else (("min_tip_clearance_mm", 2), ("min_shaft_clearance_mm", 2))
    rows = []
    for s, d in exam.get("sides", {}).items():
        if "preparation_s" in d:  # once per side: free space and nostril shafts (not any one pass's planning)
            rows.append([s, "(preparation)", _fmt(d["preparation_s"], 2)] + ["–"] * (len(header) - 3))
        for p in d.get("passes", []):
            safety = p.get("safety") or {}
            face = safety.get("min_face_clearance_mm")  # 1e9: no exterior label, the face was not judged
            safe = "–" if not safety else "yes" if safety.get("ok") else "NO"  # a refused pass had no plan to check
            rows.append([s, p["name"], _fmt(p.get("planning_s"), 2), _fmt(p.get("execution_s"), 1),
                         _fmt(p.get("path_length_mm"), 1), safe, *[_fmt(safety.get(k), n) for k, n in keys],
                         "–" if face is None or face >= 1e9 else _fmt(face, 2)])
    return header, rows


def arm_rows(exam: dict) -> tuple[list[str], list[list[str]]]:
    """Per planned pass, how the arm holds it: the planned joint path's distance to the joint limits,
    its manipulability and where the path's start configuration came from; the base placement first."""
    header = ["Side", "Pass", "Min joint margin (% of range)", "Min manipulability", "Start configuration"]
    rows = []
    base = exam.get("robot_base")
    if base:
        rows.append(["–", f"base: {base.get('description', '?')} ({exam.get('arm', 'panda')})",
                     _fmt(100 * base["min_margin"], 1) if base.get("min_margin") is not None else "–",
                     _fmt(base.get("min_manipulability"), 4),
                     f"(representative poses and {base['plan_poses']} stops of the plans)" if base.get("plan_poses")
                     else "(representative poses)"])
    for s, d in exam.get("sides", {}).items():
        for p in d.get("passes", []):
            j = p.get("joints")
            if j:
                rows.append([s, p["name"], _fmt(100 * j["min_joint_margin"], 1), _fmt(j["min_manipulability"], 4),
                             j.get("start", "–")])
    return header, rows


def contact_rows(exam: dict) -> tuple[list[str], list[list[str]]]:
    """Per executed pass, the scope's contact with the mucosa as the execution monitor measured it."""
    header = ["Side", "Pass", "Max indentation (mm)", "Contact length (mm)", "Peak force (N)",
              "Time in contact (s)", "Min hard clearance (mm)", "Structures touched"]
    rows = []
    for s, d in exam.get("sides", {}).items():
        for p in d.get("passes", []):
            c = p.get("contact")
            if not c:
                continue
            touched = ", ".join(c.get("structures_touched") or []) or "none"
            rows.append([s, p["name"], _fmt(c.get("max_indentation_mm"), 2), _fmt(c.get("contact_length_mm"), 1),
                         _fmt(c.get("peak_force_n"), 2), _fmt(c.get("contact_time_s"), 1),
                         _fmt(c.get("min_hard_clearance_mm"), 2), touched])
    return header, rows


def agreement_rows(agreements: dict) -> tuple[list[str], list[list[str]]]:
    """Table I style rows from ``{side: Agreement.to_json()}``."""
    header = ["Structure", "Side", "IoU", "Recall"]
    rows = []
    for side, a in agreements.items():
        for key, iou in a["iou"].items():
            rows.append([key, side, _fmt(iou), _fmt(a["recall"].get(key))])
    return header, rows


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def html_table(header: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def write_report(out_dir: Path, exam: dict, pictures: dict[str, Path] | None = None,
                 agreements: dict | None = None, title: str = "EndoNav examination report") -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` into ``out_dir``.

    Parameters
    ----------
    exam : dict
        The content of ``exam.json``.
    pictures : dict of caption -> Path
        PNG files (relative links in Markdown, embedded in HTML).
    agreements : dict, optional
        ``{side: Agreement.to_json()}`` against a reference examination.
    """
    out_dir = Path(out_dir)
    pictures = pictures or {}
    passes = passes_rows(exam)
    sections = ([("Passes", passes)] if passes[1] else []) + [
        ("Coverage by structure (%)", coverage_rows(exam)), ("Planning and execution", timing_rows(exam)),
        ("Contact during execution", contact_rows(exam)), ("The arm", arm_rows(exam))]
    note = undone_summary(exam)
    if agreements:
        sections.append(("Agreement with the reference examination (%)", agreement_rows(agreements)))
    md = [f"# {title}", "", f"Head: `{exam.get('head')}`; protocol: {exam.get('protocol', {}).get('name', '')}; "
          f"scope: {exam.get('scope', {}).get('optics_deg', 0)}°." + (f" {note}" if note else ""), ""]
    for heading, (h, r) in sections:
        md += [f"## {heading}", "", markdown_table(h, r), ""]
    if agreements:
        for side, a in agreements.items():
            m = a["macro"]
            md.append(f"- {side}: macro IoU {m['iou_mean']:.1f} ± {m['iou_sd']:.1f}, "
                      f"recall {m['recall_mean']:.1f} ± {m['recall_sd']:.1f}")
        md.append("")
    for caption, path in pictures.items():
        md += [f"### {caption}", "", f"![{caption}]({Path(path).relative_to(out_dir) if Path(path).is_relative_to(out_dir) else path})", ""]
    md_path = out_dir / "report.md"
    md_path.write_text("\n".join(md))

    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;"
             "text-align:right}th{background:#eee}td:first-child{text-align:left}img{max-width:100%}")
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{style}</style></head><body><h1>{html.escape(title)}</h1>",
             (f"<p>Head: <code>{html.escape(str(exam.get('head')))}</code>"
              + (f" {html.escape(note)}" if note else "") + "</p>")]
    for heading, (h, r) in sections:
        parts += [f"<h2>{html.escape(heading)}</h2>", html_table(h, r)]
    for caption, path in pictures.items():
        data = base64.b64encode(Path(path).read_bytes()).decode()
        parts += [f"<h3>{html.escape(caption)}</h3>", f"<img alt='{html.escape(caption)}' src='data:image/png;base64,{data}'>"]
    parts.append("</body></html>")
    html_path = out_dir / "report.html"
    html_path.write_text("\n".join(parts))
    return md_path, html_path
