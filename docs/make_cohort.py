"""Write ``docs/cohort.md`` (and its box plot) from a finished (or partly finished) cohort study.

Run::

    .venv/bin/python docs/make_cohort.py --study DIR [--robust DIR] [--throughput FILE.json] [--commit REV]

``DIR`` is an ``endonav cohort --out`` folder (``cohort.parquet``, ``cohort.json``,
``tasks.log``). Everything in the page is read from those files: a head that is
still pending is counted as such, never guessed. ``--robust`` adds the
robustness table of a study run with ``--trials`` (its ``robustness.json``);
``--throughput`` the heads-per-hour measurement of
``benchmarks/bench_cohort_throughput.py``. The study files behind ``docs/cohort.md`` are kept in
``docs/data/`` (``--study docs/data/cohort_bound --robust docs/data/robust --throughput
docs/data/cohort_throughput.json`` re-makes the page; ``docs/data/cohort100`` is the earlier 100-head study,
without the bound, that the page's notes compare with).
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import platform
import re
from pathlib import Path

import numpy as np

from endonav.evaluation.report import EVALUATED  # the structures docs/results.md counts cells of
from endonav.study.trials import robust_margin_mm

DOCS = Path(__file__).resolve().parent
SIDES = ("left", "right")
#: Structures shown, in the report's order (the evaluated six, then the others the table holds).
STRUCTURES = EVALUATED + ("septum", "inferior_meatus", "choana")



#: Which phantom the recorded study examined (said on the page until the study is run again).
PHANTOM_NOTE = ("The study's heads are the phantom whose inferior turbinate's tail tapers off the lateral wall, so "
                "that the passage widens into the choana (2026-12-17, `3aeeabf`; docs/anatomy.md), the robustness "
                "rows too (run again 2026-12-18 on `a6bdb75`, all but the combined row).")

def read_rows(study: Path) -> list[dict]:
    """The study's table as a list of row dicts (``cohort.parquet``)."""
    import pyarrow.parquet as pq

    return pq.read_table(study / "cohort.parquet").to_pylist()


def _nice(name: str) -> str:
    return name.replace("_", " ")


def final_rows(rows: list[dict]) -> list[dict]:
    """The last pass's row of each nominal head × side (its coverage and bound are the whole examination's)."""
    last: dict[tuple, dict] = {}
    for r in rows:
        if r["trial"] != 0 or r["status"] == "error":
            continue
        key = (r["head"], r["side"])
        if key not in last or r["pass_index"] > last[key]["pass_index"]:
            last[key] = r
    return list(last.values())


def final_coverage(rows: list[dict]) -> dict[str, list[float]]:
    """Per structure, the coverage of each nominal head × side after its last pass (percent)."""
    out = {s: [] for s in STRUCTURES}
    for r in final_rows(rows):
        for s in STRUCTURES:
            v = r.get(f"coverage_{s}")
            if v is not None and not np.isnan(v):
                out[s].append(float(v))
    return out


def bound_lines(rows: list[dict]) -> list[str]:
    """Coverage against the visibility upper bound per structure (empty when the study ran without the bound)."""
    last = final_rows(rows)
    if not any(r.get(f"upper_bound_{s}") is not None and not np.isnan(r[f"upper_bound_{s}"])
               for r in last for s in STRUCTURES if f"upper_bound_{s}" in r):
        return []
    lines = ["### Coverage against the visibility upper bound", "",
             "Per head side, coverage divided by the side's visibility upper bound (the union of the views of "
             "every feasible pose of the bound's converged search, with the examination's own poses), for the "
             "sides where the bound is above 0. Target: 90 % of the bound.", "",
             "| structure | bound mean (%) | coverage / bound, mean | median | min | sides ≥ 90 % of bound |",
             "|---|---|---|---|---|---|"]
    met = total = met6 = total6 = 0
    for s in STRUCTURES:
        if not any(f"upper_bound_{s}" in r for r in last):  # the table has bounds of the evaluated ones only
            continue
        pairs = [(r.get(f"coverage_{s}"), r.get(f"upper_bound_{s}")) for r in last]
        pairs = [(c, b) for c, b in pairs if c is not None and b is not None and not np.isnan(c) and not np.isnan(b)]
        bounds = np.array([b for _, b in pairs], float)
        ratio = np.array([c / b for c, b in pairs if b > 0], float)
        if not len(ratio):
            lines.append(f"| {_nice(s)} | {bounds.mean():.1f} | – | – | – | 0 of 0 |" if len(bounds) else
                         f"| {_nice(s)} | – | – | – | – | 0 of 0 |")
            continue
        n_met = int((ratio >= 0.9 - 1e-9).sum())
        met, total = met + n_met, total + len(ratio)
        if s in EVALUATED:
            met6, total6 = met6 + n_met, total6 + len(ratio)
        lines.append(f"| {_nice(s)} | {bounds.mean():.1f} | {100 * ratio.mean():.0f} % | {100 * np.median(ratio):.0f} % "
                     f"| {100 * ratio.min():.0f} % | {n_met} of {len(ratio)} |")
    lines += ["", f"Structure × side cells at ≥ 90 % of their bound: **{met} of {total}**; of the six structures "
              f"docs/results.md evaluates (nasal cavity to nasopharynx), **{met6} of {total6}**.", ""]
    return lines


def _stats(v) -> str:
    v = np.asarray(v, float)
    if not len(v):
        return "| – | – | – | – | 0 |"
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return f"| {v.mean():.1f} ± {v.std():.1f} | {med:.1f} | {q1:.1f}–{q3:.1f} | {v.min():.1f}–{v.max():.1f} | {len(v)} |"


def _reason_class(reason: str) -> str:
    """A refusal's reason without its numbers (so that the same cause on different heads counts once)."""
    reason = re.sub(r"\((left|right)\)", "(side)", reason or "")
    reason = re.sub(r"\b(left|right)\b", "<side>", reason)
    reason = re.sub(r"-?\d+(\.\d+)?", "#", reason)
    return reason[:160]


def box_plot(cov: dict[str, list[float]], path: Path, n_sides: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s for s in STRUCTURES if cov[s]]
    fig, ax = plt.subplots(figsize=(9, 4.2), facecolor="white")
    ax.boxplot([cov[s] for s in names], whis=(0, 100), widths=0.6)
    ax.set_xticks(range(1, len(names) + 1), [_nice(s) for s in names], rotation=25, ha="right", fontsize=8)
    ax.set_ylabel("coverage after the examination (%)")
    ax.set_ylim(-2, 102)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(f"Per-structure coverage, {n_sides} head sides (whiskers: min–max)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def study_sections(study: Path, rows: list[dict], state: dict) -> list[str]:
    """The nominal study: what was examined, coverage, safety and contact, failures, timing."""
    nominal = [r for r in rows if r["trial"] == 0]
    counts = state.get("counts", {})
    heads = state.get("heads", {})
    settings = state.get("settings", {})
    errors = [r for r in nominal if r["status"] == "error"]
    passes = [r for r in nominal if r["status"] != "error"]
    lines = ["## The study", ""]
    lines.append(f"Heads: {len(heads)} in the study; **{counts.get('done', 0)} examined**, "
                 f"{counts.get('error', 0)} failed with an error, {counts.get('pending', 0)} not yet run "
                 f"(the table holds only finished heads). Scope {settings.get('scope')}, sides "
                 f"{', '.join(settings.get('sides', []))}, arm {settings.get('arm')}, visibility upper bound "
                 f"{'on' if settings.get('config', {}).get('upper_bound') else 'off'}.")
    lines.append("")
    by_pass = collections.OrderedDict()
    for r in passes:
        by_pass.setdefault(r["pass_name"], collections.Counter())[r["status"]] += 1
    lines += ["### Passes", "", "| pass | done | refused | failed |", "|---|---|---|---|"]
    for name, c in by_pass.items():
        lines.append(f"| {name} | {c['done']} | {c['refused']} | {c['failed']} |")
    total = collections.Counter(r["status"] for r in passes)
    lines.append(f"| **all** | **{total['done']}** | **{total['refused']}** | **{total['failed']}** |")
    lines.append("")

    cov = final_coverage(rows)
    n_sides = max((len(v) for v in cov.values()), default=0)
    box_plot(cov, DOCS / "cohort_coverage.png", n_sides)
    lines += ["### Coverage per structure", "",
              "Coverage of each head side after its whole examination (the table's coverage after the last "
              "pass), percent of the structure's airway-facing surface samples; a pass left undone adds nothing.",
              "", "![coverage box plots](cohort_coverage.png)", "",
              "| structure | mean ± SD | median | IQR | min–max | sides |", "|---|---|---|---|---|---|"]
    for s in STRUCTURES:
        lines.append(f"| {_nice(s)} " + _stats(cov[s]))
    lines.append("")
    lines += bound_lines(rows)

    done = [r for r in passes if r["status"] == "done"]
    ind = np.array([r["max_indentation_mm"] for r in done if r["max_indentation_mm"] is not None], float)
    hard = np.array([r["min_hard_clearance_mm"] for r in done if r["min_hard_clearance_mm"] is not None], float)
    force = np.array([r["peak_force_n"] for r in done if r["peak_force_n"] is not None], float)
    lines += ["### Safety and contact (executed passes)", "",
              "Measured by the execution monitor on the real head with its own code (the safety model: "
              "indentation ≤ 1 mm, hard clearance ≥ 0.5 mm, force ≤ 2 N).", "",
              "| figure | passes | min | median | 95th pct | max |", "|---|---|---|---|---|---|"]
    for label, v in (("largest indentation (mm)", ind), ("least hard clearance (mm)", hard),
                     ("peak force (N)", force)):
        if len(v):
            lines.append(f"| {label} | {len(v)} | {v.min():.2f} | {np.median(v):.2f} | "
                         f"{np.percentile(v, 95):.2f} | {v.max():.2f} |")
    if len(hard):
        lines.append("")
        lines.append(f"Passes within 0.5 mm of bone: **{int((hard < 0.5).sum())}** of {len(hard)} "
                     f"(least {hard.min():.3f} mm); indentation over 1 mm: **{int((ind > 1.0).sum())}**; "
                     f"force over 2 N: **{int((force > 2.0).sum())}**; monitor stops: "
                     f"**{sum(1 for r in passes if r['stage'] == 'monitor')}**.")
    stopped = [r for r in passes if r["status"] == "failed"]
    if stopped:
        lines += ["", "Passes that failed on the robot (the monitor measures the executed run, densely; the plan's "
                  "check passed for each):", ""]
        lines += [f"- {r['head']} {r['side']}, {r['pass_name']}: {r['stage']}: {r['reason']}" for r in stopped]
    lines.append("")

    lines += ["### Passes left undone, by reason", "",
              "| stage | reason (numbers and sides removed) | passes |", "|---|---|---|"]
    reasons = collections.Counter((r["stage"], _reason_class(r["reason"])) for r in passes if r["status"] != "done")
    for (stage, why), n in reasons.most_common(12):
        lines.append(f"| {stage} | {why.replace('|', '/')} | {n} |")
    if len(reasons) > 12:
        lines.append(f"| … | {len(reasons) - 12} other reasons | {sum(n for _, n in reasons.most_common()[12:])} |")
    lines.append("")
    if errors:
        lines += ["Heads that failed with an error:", ""]
        lines += [f"- {r['head']}: {r['error']}" for r in errors]
        lines.append("")

    elapsed = np.array([h["elapsed_s"] for h in heads.values() if h.get("state") == "done" and h.get("elapsed_s")])
    planning = np.array([r["planning_s"] for r in passes if r["planning_s"] is not None], float)
    execution = np.array([r["execution_s"] for r in done if r["execution_s"] is not None], float)
    lines += ["### Timing", ""]
    if len(elapsed):
        lines.append(f"- Wall time per head (both sides, the whole protocol, on a shared 2-core machine): mean "
                     f"{elapsed.mean():.0f} s, median {np.median(elapsed):.0f} s, {elapsed.min():.0f}–"
                     f"{elapsed.max():.0f} s.")
    if len(planning):
        lines.append(f"- Planning per pass (done or refused): mean {planning.mean():.2f} s, median "
                     f"{np.median(planning):.2f} s, max {planning.max():.2f} s.")
    if len(execution):
        lines.append(f"- Simulated execution per done pass: mean {execution.mean():.0f} s, "
                     f"max {execution.max():.0f} s of robot time.")
    lines.append("")
    return lines


def robustness_section(robust: Path) -> list[str]:
    """The robustness table from ``robustness.json`` of a trial study (see :mod:`endonav.study.trials`)."""
    data = json.loads((robust / "robustness.json").read_text())
    groups = data.get("groups", [])
    lines = ["## Robustness to registration error, calibration error and congestion change", ""]
    if not groups:
        return lines + ["(no trials recorded)", ""]
    heads = max(g["heads"] for g in groups)
    # registration alone first (by σ), then calibration alone, congestion alone, then combinations
    kinds = ("sigma_registration_mm", "sigma_calibration_mm", "congestion_change")

    def order(g):
        nonzero = [i for i, k in enumerate(kinds) if g[k]]
        return (len(nonzero), nonzero, [g[k] for k in kinds], g["robust"])

    lines += [
        f"{heads} heads (the first {heads} of the study), {groups[0]['trials'] // heads} trials each per setting; "
        "the plan made on the nominal head is replayed, without re-planning, in a perturbed true patient "
        "(`endonav.study.perturb`): a rigid registration error whose RMS target registration error over the "
        "nasal cavity is exactly σ_reg; a robot calibration error (base and hand–eye, each a rigid error about "
        "its own origin) whose RMS tip position error over the examination's executed tip poses is exactly "
        "σ_cal; a congestion change x, the true patient's mucosa congested by x (0–1) above the decongested "
        "head the plan was made on. Contact and clearance are measured on the true patient by the project's "
        "independent code, as the robot would perform the plan blind to the error. `--robust` re-plans "
        "every head with its free space shrunk by the margin "
        f"k_reg·σ_reg + k_cal·σ_cal + x·(largest swelling) (k_reg = {data.get('k_registration')}, "
        f"k_cal = {data.get('k_calibration')}, the largest swelling {robust_margin_mm(0, 0, 1):g} mm, the "
        "inferior turbinate's at full congestion in the mucosa model): the scope keeps that much more from "
        "mucosa and bone; "
        "`endonav.study.trials.robust_margin_mm`). Probabilities are per trial (a trial: one head side's whole "
        "examination); trials of sides whose plan executes nothing count as unharmed.", "",
        "| σ_reg (mm) | σ_cal (mm) | congestion change | plan | share of passes executed | "
        "P(hard clearance < 0.5 mm) | P(bone contact) | "
        "P(indentation > 1 mm) | P(monitor stop) | largest indentation q50 / q99 / max (mm) | "
        "least hard clearance q1 / min (mm) | coverage lost, mean (pp) | coverage the margin costs (pp) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def f(v, digits=2):
        return "–" if v is None else f"{v:.{digits}f}"

    for g in sorted(groups, key=order):
        plan = "nominal" if not g["robust"] else f"robust (+{g['planning_margin_mm']:.3g} mm)"
        ind, hard, lost = g["max_indentation_mm"], g["min_hard_clearance_mm"], g["coverage_lost_pp"]
        lines.append(
            f"| {g['sigma_registration_mm']:g} | {g['sigma_calibration_mm']:g} | {g['congestion_change']:g} | "
            f"{plan} | {100 * g['passes_executed']:.0f} % | "
            f"{f(g['p_hard_violation'], 3)} | {f(g['p_bone_contact'], 3)} | {f(g['p_indentation_over_limit'], 3)} | "
            f"{f(g['p_monitor_stop'], 3)} | {f(ind['q50'])} / {f(ind['q99'])} / {f(ind['max'])} | "
            f"{f(hard['q1'])} / {f(hard['min'])} | {f(lost['mean'], 1)} | {f(g['robust_coverage_cost_pp'], 1)} |")
    lines.append("")
    return lines


def throughput_section(path: Path) -> list[str]:
    data = json.loads(path.read_text())
    lines = ["## Throughput", "", data.get("description", ""), "",
             "| workers | heads | wall (s) | heads per hour | per worker |", "|---|---|---|---|---|"]
    for r in data["runs"]:
        lines.append(f"| {r['workers']} | {r['heads']} | {r['wall_s']:.0f} | {r['heads_per_hour']:.0f} | "
                     f"{r['heads_per_hour'] / r['workers']:.0f} |")
    lines.append("")
    if data.get("cluster_note"):
        lines += [data["cluster_note"], ""]
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", type=Path, required=True)
    p.add_argument("--robust", type=Path, default=None)
    p.add_argument("--throughput", type=Path, default=None)
    p.add_argument("--commit", default="")
    p.add_argument("--command", default="")
    p.add_argument("--notes", type=Path, default=DOCS / "cohort_notes.md",
                   help="hand-written reading of the study, appended when the file exists")
    p.add_argument("--out", type=Path, default=DOCS / "cohort.md")
    a = p.parse_args()
    state = json.loads((a.study / "cohort.json").read_text())
    rows = read_rows(a.study)
    today = datetime.date.today().isoformat()
    lines = ["# Cohort and robustness studies", "",
             f"Recorded {today} on {platform.processor() or platform.machine()}, 2 cores, Python "
             f"{platform.python_version()}" + (f", commit `{a.commit}`" if a.commit else "") + "."
             + (f" Command: `{a.command}`." if a.command else ""), "",
             "Made by `docs/make_cohort.py` from the study's own files (`cohort.parquet`, `cohort.json`).", "",
             PHANTOM_NOTE, ""]
    lines += study_sections(a.study, rows, state)
    if a.robust is not None:
        lines += robustness_section(a.robust)
    if a.throughput is not None:
        lines += throughput_section(a.throughput)
    if a.notes is not None and a.notes.is_file():
        lines += ["", a.notes.read_text().rstrip()]
    a.out.write_text("\n".join(lines).rstrip() + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
