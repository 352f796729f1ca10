"""Robustness trials on real geometry: the sampling, σ = 0, a large σ, reproducibility, the monitor, resuming, --robust.

One tiny nominal examination of phantom 0 (one pass, left side, 4 mm 0° scope) serves every test; the
trials read it as a cohort study's trial phase does. Most tests run the trial task in this process;
the resume test runs the trial phase on a real LocalCluster of one worker process.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from endonav.study.cohort import CohortTask, examine_head, read_table, run_cohort
from endonav.study.spec import HeadEntry
from endonav.study.trials import (
    TrialSettings,
    TrialTask,
    read_pass_runs,
    replay_contact,
    robust_dir,
    run_trial_task,
    run_trials,
    trial_file,
    trial_perturbation,
)
from tests.cli_checks import one_line_error, run_cli
from tests.study.conftest import SIDES, TINY_CONFIG, TINY_PROTOCOL, log_lines, tiny

HEAD = HeadEntry("phantom:0", "phantom-0")
SCOPE = "4.0/0"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A study folder with phantom 0's finished tiny examination (run in this process) and its table."""
    out = tmp_path_factory.mktemp("trials") / "study"
    state = _examine(out / "heads" / HEAD.name, TINY_CONFIG)
    result = run_cohort([HEAD], out, **tiny())  # finished already: no task, only the table and cohort.json
    assert result.submitted == 0
    return out, state


def _examine(out_dir, config) -> dict:
    """The cohort task's examination, in this process, on the anatomy object the trials use (shared caches)."""
    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.study.cohort import _CohortExamination

    return _CohortExamination(_anatomy(), HEAD.head, out_dir, SIDES, TINY_PROTOCOL, scope_from_spec(SCOPE),
                              config).run(resume=True)


def _task(out, settings: TrialSettings, trials, exam_dir=None, tag_dir=None) -> TrialTask:
    exam_dir = exam_dir or out / "heads" / HEAD.name
    return TrialTask(HEAD, str(exam_dir), str(tag_dir or out / "trials" / HEAD.name / settings.tag), "left", settings,
                     tuple(trials), SCOPE, TINY_CONFIG.frame_fps, TINY_CONFIG.sample_spacing_mm,
                     str(out / "tasks.log"))


def _records(task: TrialTask) -> list[dict]:
    return [json.loads(trial_file(task.trial_dir, task.side, k).read_text()) for k in task.trials]


def _run(task: TrialTask) -> list[dict]:
    got = run_trial_task(task)
    assert "error" not in got, got.get("traceback")
    return _records(task)


def _anatomy():
    from endonav.study.trials import _anatomy as cached

    return cached(HEAD.head, None)


# ----------------------------------------------------------------------------------------------- sampling
def test_registration_and_calibration_errors_have_the_requested_rms(study):
    out, state = study
    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.robot.model import default_flange_T_tip_m

    anatomy = _anatomy()
    # the test's own targets: every nasal-cavity voxel centre (the sampler uses a regular subsample)
    ids = [e.id for e in anatomy.label_table if e.structure == "nasal_cavity"]
    ijk = np.argwhere(np.isin(anatomy.labels, ids)).astype(float)
    P = ijk @ anatomy.affine[:3, :3].T + anatomy.affine[:3, 3]
    B = np.asarray(state["robot_base"]["world_T_base_mm"], float)
    F = default_flange_T_tip_m(scope_from_spec(SCOPE))
    F[:3, 3] *= 1000
    with np.load(out / "heads" / HEAD.name / "left" / "pass_1" / "execution.npz") as z:
        tips = z["world_T_tip_mm"]
    for sigma in (0.5, 2.0):
        for trial in (1, 2):
            p = trial_perturbation(HEAD.head, trial, TrialSettings(sigma, sigma), anatomy, state,
                                   out / "heads" / HEAD.name, scope_from_spec(SCOPE))
            T = p.true_T_model
            d = P @ T[:3, :3].T + T[:3, 3] - P
            assert np.sqrt(np.mean((d ** 2).sum(1))) == pytest.approx(sigma, rel=0.01)
            assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))  # rigid
            # calibration: the true tip is world_T_base · δB · base_T_flange(q) · δH · flange_T_tip
            base_T_flange = np.linalg.inv(B) @ tips @ np.linalg.inv(F)
            true = B @ p.base_T_base_true @ base_T_flange @ p.flange_T_flange_true @ F
            e = true[:, :3, 3] - tips[:, :3, 3]
            assert np.sqrt(np.mean((e ** 2).sum(1))) == pytest.approx(sigma, rel=0.05)  # RMS over every 10th tip
    a = trial_perturbation(HEAD.head, 1, TrialSettings(1.0), anatomy, state, out / "heads" / HEAD.name,
                           scope_from_spec(SCOPE))
    b = trial_perturbation(HEAD.head, 2, TrialSettings(1.0), anatomy, state, out / "heads" / HEAD.name,
                           scope_from_spec(SCOPE))
    assert not np.allclose(a.true_T_model, b.true_T_model)  # trials differ in the error's direction


# ----------------------------------------------------------------------------------------------- σ = 0
def test_sigma_zero_reproduces_the_nominal_examination_exactly(study):
    out, state = study
    settings = TrialSettings(0.0, 0.0, 0.0)
    (rec,) = _run(_task(out, settings, [1]))
    nominal = state["sides"]["left"]["passes"][0]
    assert nominal["status"] == "done"
    (p,) = rec["passes"]
    c = nominal["contact"]
    assert p["max_indentation_mm"] == c["max_indentation_mm"]
    assert p["min_hard_clearance_mm"] == c["min_hard_clearance_mm"]
    assert p["peak_force_n"] == c["peak_force_n"]
    assert p["coverage_after"] == nominal["coverage_after"]
    assert not p["monitor_stop"] and not p["hard_violation"] and not p["indentation_violation"]
    assert rec["perturbation"]["tre_rms_mm"] == 0.0


# ----------------------------------------------------------------------------------------------- large σ
def test_a_large_error_breaks_what_the_nominal_plan_keeps(study):
    out, state = study
    nominal = state["sides"]["left"]["passes"][0]["contact"]
    assert nominal["min_hard_clearance_mm"] >= 0.5  # the nominal plan keeps the hard clearance
    recs = _run(_task(out, TrialSettings(3.0, 0.0, 0.0), [1, 2, 3]))
    passes = [r["passes"][0] for r in recs]
    assert any(p["hard_violation"] or p["monitor_stop"] for p in passes)
    # most trials come closer to bone than the plan did (an error along the plan's straight insertion
    # slides it along itself: one of these three keeps 0.62 mm against the plan's 0.60)
    assert sum(p["min_hard_clearance_mm"] < nominal["min_hard_clearance_mm"] for p in passes) >= 2
    assert all(p["monitor_stop"] == (p["monitor_check"] is not None) for p in passes)


def test_trials_are_reproducible_from_their_seed(study, tmp_path):
    out, _ = study
    settings = TrialSettings(1.0, 1.0, 0.0)
    a = _run(_task(out, settings, [2]))
    b = _run(_task(out, settings, [2], tag_dir=tmp_path / "again"))
    strip = ("trial_s", "worker")
    assert [{k: v for k, v in r.items() if k not in strip} for r in a] == \
        [{k: v for k, v in r.items() if k not in strip} for r in b]


def test_the_fast_replay_stops_where_the_monitor_does(study):
    """The vectorised screen + confirmation equals the monitor run step by step on perturbed runs."""
    out, state = study
    from endonav.anatomy.contact import SafetyModel
    from endonav.endoscope.catalogue import scope_from_spec
    from endonav.sim.monitor import SafetyMonitor

    anatomy, scope = _anatomy(), scope_from_spec(SCOPE)
    model = SafetyModel.from_json(state["safety"])
    (run,) = read_pass_runs(out / "heads" / HEAD.name, state, "left")
    for trial, sigma in ((1, 0.5), (2, 1.5)):
        pert = trial_perturbation(HEAD.head, trial, TrialSettings(sigma, sigma), anatomy, state,
                                  out / "heads" / HEAD.name, scope)
        T = pert.true_tips(run.world_T_tip_mm)
        fast = replay_contact(anatomy, "left", scope, model, T, run.times)
        inf = np.full(1, np.inf)
        mon = SafetyMonitor(anatomy, "left", scope, -inf, inf, safety_model=model)
        stop = None
        for k in range(len(T)):
            stop = mon.check_shaft(k, float(run.times[k]), T[k])
            if stop is not None:
                break
        assert (fast["stop"] is None) == (stop is None)
        if stop is not None:
            assert (fast["stop_step"], fast["stop"].check) == (stop.step, stop.check)
        # up to the stop the monitor's statistics are bounded by the whole run's
        st = mon.contact_stats()
        assert fast["max_indentation_mm"] >= st["max_indentation_mm"]
        assert fast["min_hard_clearance_mm"] <= st["min_hard_clearance_mm"]


def test_a_congested_true_patient_is_pressed_harder_with_the_bone_where_it_was(study):
    out, state = study
    nominal = state["sides"]["left"]["passes"][0]
    (rec,) = _run(_task(out, TrialSettings(0.0, 0.0, 1.0), [1]))
    (p,) = rec["passes"]
    # the mucosa swells into the airway: the same run indents it more; the hard layer has not moved
    assert p["max_indentation_mm"] > nominal["contact"]["max_indentation_mm"] + 0.1
    assert p["min_hard_clearance_mm"] == pytest.approx(nominal["contact"]["min_hard_clearance_mm"], abs=1e-6)
    assert rec["perturbation"]["congestion_change"] == 1.0


# ----------------------------------------------------------------------------------------------- the study
def test_a_resumed_trial_phase_runs_no_finished_trial_twice(study):
    out, _ = study
    from distributed import LocalCluster

    settings = TrialSettings(1.0, 0.5, 0.0)
    kw = {"scope": SCOPE, "sides": SIDES, "config": TINY_CONFIG, "protocol": TINY_PROTOCOL}

    def started() -> list:
        return [e for e in log_lines(out, "trial-start") if e[3] == settings.tag]

    with LocalCluster(n_workers=1, processes=True, threads_per_worker=1, dashboard_address=None,
                      silence_logs=40) as cluster:
        first = run_trials([HEAD], out, settings, 2, scheduler=cluster.scheduler_address, **kw)
        assert (first.submitted, first.trials_run, first.errors) == (1, 2, [])
        assert [e[4] for e in started()] == ["1", "2"]
        stamps = {p: p.stat().st_mtime_ns for p in (out / "trials").rglob("trial_*.json")}
        table = read_table(out)
        again = run_trials([HEAD], out, settings, 2, scheduler=cluster.scheduler_address, **kw)
        assert (again.submitted, again.trials_run) == (0, 0)
        assert len(started()) == 2
        assert {p: p.stat().st_mtime_ns for p in (out / "trials").rglob("trial_*.json")} == stamps
        assert read_table(out) == table
        more = run_trials([HEAD], out, settings, 3, scheduler=cluster.scheduler_address, **kw)
        assert (more.submitted, more.trials_run) == (1, 1)
        assert [e[4] for e in started()] == ["1", "2", "3"]
    rows = [r for r in read_table(out) if r["trial"] and r["sigma_registration_mm"] == 1.0
            and r["sigma_calibration_mm"] == 0.5]
    assert [r["trial"] for r in rows] == [1, 2, 3]
    for r in rows:
        assert r["robust"] is False and r["congestion_change"] == 0.0 and r["coverage_lost"] is not None
        assert r["tre_rms_mm"] == pytest.approx(1.0) and r["tip_error_rms_mm"] == pytest.approx(0.5)
        assert isinstance(r["monitor_stop"], bool) and r["min_hard_clearance_mm"] is not None
    assert any(r["trial"] == 0 for r in read_table(out))  # the nominal rows stay
    summary = json.loads((out / "robustness.json").read_text())
    (group,) = [g for g in summary["groups"] if g["sigma_registration_mm"] == 1.0 and g["sigma_calibration_mm"] == 0.5]
    assert group["trials"] == 3 and 0 <= group["p_hard_violation"] <= 1
    assert set(group["max_indentation_mm"]) == {"q50", "q90", "q99", "max"}


def test_robust_planning_reduces_violations(study):
    out, _ = study
    sigma = 0.3  # a margin of 0.675 mm: the 4 mm scope still passes this nostril (1.1 mm would not)
    plain, robust = TrialSettings(sigma, 0.0), TrialSettings(sigma, 0.0, robust=True)
    assert robust.margin_mm > 0
    exam_dir = out / robust_dir(robust) / HEAD.name
    config = dataclasses.replace(TINY_CONFIG, planning_margin_mm=robust.margin_mm)
    state = _examine(exam_dir, config)
    assert state["config"]["planning_margin_mm"] == robust.margin_mm
    # the cohort's own task finds it finished
    assert examine_head(CohortTask(HEAD, str(exam_dir), SIDES, SCOPE, config, TINY_PROTOCOL))["reused"] is True
    trials = [1, 2, 3, 4]
    a = [r["passes"][0] for r in _run(_task(out, plain, trials))]
    b = [r["passes"][0] for r in _run(_task(out, robust, trials, exam_dir=exam_dir))]
    assert all(p["executed"] for p in a + b)  # the robust plan is still carried out
    print("plain", [(round(p["min_hard_clearance_mm"], 3), p["hard_violation"], p["monitor_stop"]) for p in a])
    print("robust", [(round(p["min_hard_clearance_mm"], 3), p["hard_violation"], p["monitor_stop"]) for p in b])
    assert sum(p["hard_violation"] for p in a) > 0  # at this σ the nominal plan breaks the hard clearance ...
    assert sum(p["hard_violation"] for p in b) == 0  # ... and the robust one does not
    assert min(p["min_hard_clearance_mm"] for p in b) > min(p["min_hard_clearance_mm"] for p in a)


# ----------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("options, fragment", [
    (("--trials", "3", "--registration-mm", "-1"), "--registration-mm must be a finite number >= 0"),
    (("--trials", "3", "--calibration-mm", "-0.5"), "--calibration-mm must be a finite number >= 0"),
    (("--trials", "3"), "--trials needs an error to apply"),
    (("--trials", "0", "--registration-mm", "1"), "--trials must be a whole number >= 1"),
    (("--registration-mm", "1"), "--registration-mm needs --trials"),
    (("--robust",), "--robust needs --trials"),
    (("--trials", "2", "--congestion-change", "1.5"), "--congestion-change must be within 0–1"),
])
def test_bad_trial_options(capsys, tmp_path, options, fragment):
    rc, out, err = run_cli(capsys, "cohort", "--heads", "phantom:0", "--out", tmp_path / "study", *options)
    one_line_error(rc, err, fragment)
    assert not (tmp_path / "study").exists()
