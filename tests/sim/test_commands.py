"""``endonav execute``: runs a plan file, user mistakes exit 2 with one line."""

import json

from tests.robot import robot_cases

from endonav.cli.main import main
from endonav.robot.trajectory import insertion_trajectory


def test_execute_command_runs_a_plan(tmp_path, capsys):
    plan = tmp_path / "plan.json"
    traj = insertion_trajectory(robot_cases.phantom_head(0), "left", depth_mm=15.0, roll_deg=0.0)
    plan.write_text(json.dumps(traj.to_json()))
    base = tmp_path / "base.json"  # the automatic placement is tested elsewhere; reuse it here
    base.write_text(json.dumps({"world_T_base_mm": robot_cases.placed()[1].world_T_base_mm.tolist()}))
    from endonav.anatomy.headdir import save_head

    head = save_head(robot_cases.phantom_head(0), tmp_path / "head")  # the demo head, saved (fast to load)
    rc = main(["execute", str(plan), "--out", str(tmp_path / "run"), "--head", str(head), "--fps", "0",
               "--base", str(base)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "robot base:" in out and "execution time" in out and "completed" in out
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["ok"] and report["placement"]["ok"]


def test_execute_command_user_errors(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2")
    for argv, what in [
        (["execute", str(tmp_path / "missing.json"), "--out", str(tmp_path)], "does not exist"),
        (["execute", str(bad), "--out", str(tmp_path)], "not valid JSON"),
        (["execute", str(bad), "--out", str(tmp_path), "--rate", "0"], "--rate"),
        (["execute", str(bad), "--out", str(tmp_path), "--frames", "--fps", "0"], "--frames"),
        (["execute", str(bad), "--out", str(tmp_path), "--base", str(tmp_path / "nobase.json")], ""),
        (["execute", str(bad), "--out", str(tmp_path), "--patient", "sideways"], "--patient"),
    ]:
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("error:") and what in err and len(err.strip().splitlines()) == 1
