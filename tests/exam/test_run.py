"""The examination runner on the demo head: results as it goes, resume, bad protocol commands."""

import json

import numpy as np
import pytest
import yaml

from endonav.errors import EndoNavError, PassInfeasible
from endonav.exam.protocol import load_protocol
from endonav.exam.run import ExamConfig, Examination
from endonav.exam.state import left_undone

FAST = ExamConfig(upper_bound=False, save_frames=1, view_search="light")


def write_protocol(path, passes):
    path.write_text(yaml.safe_dump({"name": "test", "passes": [{"name": n, "commands": c} for n, c in passes]}))
    return path


def test_bad_command_stops_with_its_name_and_keeps_done_passes(tmp_path, demo_head):
    proto = write_protocol(tmp_path / "p.yaml", [("posterior", ["inspect the choana"]),
                                                 ("bad", ["inspect the kidney"])])
    out = tmp_path / "exam"
    # the right side: a 4 mm scope reaches the demo head's right choana along the floor passage
    exam = Examination(demo_head, "demo", out, ("right",), load_protocol(proto), config=FAST)
    with pytest.raises(EndoNavError, match=r"command 'inspect the kidney'") as info:
        exam.run()
    assert not isinstance(info.value, PassInfeasible)  # words the protocol's author must correct: exit 2
    state = json.loads((out / "exam.json").read_text())
    done = state["sides"]["right"]["passes"]
    assert [p["name"] for p in done] == ["posterior"]
    assert done[0]["status"] == "done" and done[0]["safety"]["ok"] and done[0]["execution_s"] > 0
    assert (out / "right" / "coverage.npz").is_file() and not state["complete"]

    # Resume with the command fixed: the finished pass is kept, the rest is run.
    fixed = write_protocol(tmp_path / "q.yaml", [("posterior", ["inspect the choana"]),
                                                 ("bad", ["inspect the nasopharynx"])])
    lines = []
    state2 = Examination(demo_head, "demo", out, ("right",), load_protocol(fixed), config=FAST,
                         progress=lines.append).run(resume=True)
    passes = state2["sides"]["right"]["passes"]
    assert [p["name"] for p in passes] == ["posterior", "bad"]
    assert passes[0] == done[0]  # untouched
    assert any("already done" in m for m in lines)
    assert state2["complete"]
    cov = state2["sides"]["right"]["coverage"]
    assert cov["nasopharynx"] > 10 and cov["choana"] > 10
    # Coverage only grows: the second pass adds to the first one's map.
    assert cov["nasopharynx"] >= state["sides"]["right"]["coverage"]["nasopharynx"]


def test_a_pass_the_head_cannot_serve_is_recorded_and_the_next_is_run(tmp_path, demo_head):
    """A structure this head lacks refuses its pass (not a user mistake); the exam goes on; resume redoes nothing."""
    proto = write_protocol(tmp_path / "p.yaml", [("absent", ["inspect the superior turbinate"]),
                                                 ("posterior", ["inspect the choana"])])
    out = tmp_path / "exam"
    state = Examination(demo_head, "demo", out, ("left",), load_protocol(proto), config=FAST).run()
    first, second = passes = state["sides"]["left"]["passes"]
    assert first["status"] == "refused" and first["stage"] == "interpret"
    # its own reason, without the list of what else could be inspected
    assert first["reason"] == "command 'inspect the superior turbinate': there is no superior turbinate in this head"
    assert not (out / "left" / "pass_1").exists()  # refused before anything was planned
    assert second["name"] == "posterior" and second["status"] in ("done", "refused", "failed")  # it was tried
    assert state["complete"] and left_undone(state)[0][:2] == ("left", 1)
    executed = any(p.get("execution_s") for p in passes)
    assert (sum(state["sides"]["left"]["coverage"].values()) > 0) == executed  # only what was executed counts

    lines = []
    again = Examination(demo_head, "demo", out, ("left",), load_protocol(proto), config=FAST,
                        progress=lines.append).run(resume=True)
    assert again["sides"]["left"]["passes"] == passes
    assert "left pass 1 (absent): already refused (interpret), not retried (--fresh tries again)" in lines
    assert not any("interpreting and planning" in m for m in lines)  # nothing planned again (a pass refused
    # at the planning stage is named "already refused (planning)")


def test_a_scope_that_does_not_fit_refuses_every_pass_of_the_side(tmp_path, demo_head):
    """Too thick for the nostril: each pass is recorded as refused at preparation, and the run still completes."""
    from endonav.endoscope.scope import Endoscope

    proto = write_protocol(tmp_path / "p.yaml", [("one", ["inspect the choana"]),
                                                 ("two", ["inspect the nasopharynx"])])
    warnings = []
    state = Examination(demo_head, "demo", tmp_path / "exam", ("left",), load_protocol(proto),
                        scope=Endoscope(diameter_mm=9.0), config=ExamConfig(upper_bound=True, save_frames=0),
                        warn=warnings.append).run()
    entry = state["sides"]["left"]
    assert state["complete"] and [(p["name"], p["status"], p["stage"]) for p in entry["passes"]] == [
        ("one", "refused", "preparation"), ("two", "refused", "preparation")]
    assert all("does not fit through the left nostril" in p["reason"] for p in entry["passes"])
    assert not any(entry["coverage"].values()) and "upper_bound" not in entry
    assert len(warnings) == 1 and warnings[0].startswith("left: no visibility upper bound: the scope does not fit")


def test_resume_refuses_another_head(tmp_path, demo_head):
    proto = write_protocol(tmp_path / "p.yaml", [("one", ["inspect the choana"])])
    out = tmp_path / "exam"
    (out).mkdir()
    (out / "exam.json").write_text(json.dumps({"head": "phantom:7", "protocol": {"passes": [{"name": "one"}]},
                                               "sides": {}}))
    with pytest.raises(EndoNavError, match="not 'demo'"):
        Examination(demo_head, "demo", out, ("left",), load_protocol(proto), config=FAST).run(resume=True)


def test_resume_refuses_a_changed_anatomy(tmp_path, demo_head):
    proto = write_protocol(tmp_path / "p.yaml", [("one", ["inspect the choana"])])
    out = tmp_path / "exam"
    out.mkdir()
    state = Examination(demo_head, "demo", out, ("left",), load_protocol(proto), config=FAST)._fresh_state()
    assert state["anatomy"] == demo_head.fingerprint
    (out / "exam.json").write_text(json.dumps({**state, "anatomy": "0123456789abcdef"}))
    with pytest.raises(EndoNavError, match="different anatomy"):
        Examination(demo_head, "demo", out, ("left",), load_protocol(proto), config=FAST).run(resume=True)


def test_builtin_protocol_is_three_passes():
    p = load_protocol()
    assert len(p.passes) == 3
    assert any("middle turbinate" in c for c in p.passes[1].commands)
    assert any("Eustachian" in c for c in p.passes[2].commands)


@pytest.mark.parametrize("text, match", [
    ("passes: []", "non-empty 'passes'"),
    ("passes:\n  - name: a\n    commands: []", "non-empty list of command"),
    ("[1, 2", "cannot read protocol"),
])
def test_bad_protocol_files(tmp_path, text, match):
    (tmp_path / "p.yaml").write_text(text)
    with pytest.raises(EndoNavError, match=match):
        load_protocol(tmp_path / "p.yaml")


def test_camera_frames_include_the_step_nearest_each_viewpoint():
    from endonav.endoscope.scope import ScopePose
    from endonav.exam.run import camera_frames
    from endonav.sim.execute import ExecutionLog

    n = 101  # one second at 100 Hz, the tip sliding 1 mm per step along the shaft (−y)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = ScopePose.from_axis([0, 0, 0], [0, -1, 0]).world_T_tip[:3, :3]
    T[:, 1, 3] = -np.arange(n, dtype=float)
    log = ExecutionLog("p", "left", np.arange(n) / 100.0, np.zeros((n, 7)), np.zeros((n, 7)), T, 0.0, 100.0, 1.0)
    regular = camera_frames(log, fps=2.0)
    assert len(regular) == 3  # steps 0, 50, 100
    stop = ScopePose.from_matrix(T[23])
    frames = camera_frames(log, fps=2.0, stops=[stop])
    assert len(frames) == 4
    assert any(np.allclose(f, stop.world_T_camera) for f in frames)


@pytest.mark.parametrize("side, sign", [("left", -1.0), ("right", 1.0)])
def test_side_samples_count_the_septum_face_of_that_side(demo_head, side, sign):
    """Through one nostril only one face of the septum can be seen: coverage counts that face, all of the nasopharynx."""
    from endonav.evaluation.samples import wall_samples
    from endonav.exam.run import side_samples

    s = side_samples(demo_head, side)
    # the same samples before the side's filter (the same keys: each structure's sampling seed is its position)
    both = wall_samples(demo_head.wall, list(s.keys), 1.0, seed=0)
    sep, sep_all = s.of("septum"), both.of("septum")
    assert 0.4 < len(sep) / len(sep_all) < 0.6  # one of its two faces
    # This side's face: normals point to this side (RAS x: left is −x; its rim at floor, roof and back edge
    # faces down, up or back) and the air beside it is this airway.
    assert (sign * s.normals[sep, 0] > 0).mean() > 0.95 and (sign * s.normals[sep, 0] < -0.5).mean() < 0.01
    assert demo_head.faces_airway(s.points_mm[sep], s.normals[sep], side).all()
    other = demo_head.faces_airway(s.points_mm[sep], s.normals[sep], "right" if side == "left" else "left")
    y = s.points_mm[sep, 1]
    assert other.mean() < 0.05 and (y[other] < y.min() + 3.0).all()  # only its back edge, facing the nasopharynx
    assert len(s.of("nasopharynx")) >= 0.99 * len(both.of("nasopharynx"))  # shared air: seen whole from either side
    assert len(s.of(f"middle_turbinate_{side}")) > 100 and not len(s.of("middle_turbinate_" + ("right" if side == "left" else "left")))
