"""Where the scope presses: the execution monitor's contact points, on the wall, saved with the run.

The demo head's insertion pass (tests/robot/robot_cases.py) takes the 4 mm scope deep along the left
floor passage touching mucosa within the default safety model; the 1.9 mm scope along the same axis
path keeps clear of every wall (the 4 mm shaft indents at most ~0.46 mm, so its axis stays ≥ 1.5 mm from
tissue, more than the thin scope's 0.95 mm radius).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from tests.robot import robot_cases

from endonav.endoscope.scope import Endoscope
from endonav.sim.execute import CONTACT_MAP_FILE, execute
from endonav.sim.monitor import ContactPoints, SafetyMonitor


def _monitored(setup, diameter_mm: float):
    mon = SafetyMonitor(robot_cases.planning_head(0), "left", Endoscope(diameter_mm=diameter_mm), setup.q_lower,
                        setup.q_upper, setup.velocity_limit, setup.joint_names)
    log = execute(setup, robot_cases.timed("left"), mon, name="left insertion", side="left")
    return mon, log, mon.contact_stats()


@pytest.fixture(scope="module")
def pressed(setup):
    """The 4 mm scope's insertion, monitored in tissue mode (the planning view's model, on the real head)."""
    return _monitored(setup, 4.0)


def test_the_insertion_records_where_it_presses_on_the_wall(pressed):
    mon, log, stats = pressed
    assert mon.tissue and log.completed, log.stop and log.stop.message()
    c = log.contact
    assert isinstance(c, ContactPoints) and stats["steps_in_contact"] > 1000
    assert len(c) > 50  # a stripe of the floor passage, one point per pressed wall vertex
    n = len(c)
    assert c.points_mm.shape == (n, 3) and c.normals.shape == (n, 3) and c.indentation_mm.shape == (n,)
    # on the wall of the real anatomy (the monitor measures on the base, never the navigable view)
    base = robot_cases.phantom_head(0)
    assert getattr(mon.anatomy, "tissue_of", None) is None and mon.anatomy.fingerprint == base.fingerprint
    phi = base.sdf_at(c.points_mm)
    assert np.abs(phi).max() < 0.6, np.abs(phi).max()
    # the normals point into the airway
    np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0, atol=1e-6)
    assert np.all(base.sdf_at(c.points_mm + c.normals) > phi + 0.2)
    # the deepest press is the monitor's statistic, at its step, a shaft radius less the indentation off the axis
    assert c.max_indentation_mm == stats["max_indentation_mm"] > 0.0
    i = int(np.argmax(c.indentation_mm))
    assert c.step[i] == stats["max_indentation_step"]
    off_axis = np.linalg.norm(c.points_mm[i] - stats["max_indentation_point_mm"])
    assert off_axis == pytest.approx(Endoscope().radius_mm - c.max_indentation_mm, abs=0.3)
    assert np.all(c.indentation_mm > 0) and c.indentation_mm.max() <= mon.safety_model.max_indentation_mm
    # the tissue pressed, by structure, is what the statistics say was touched
    assert sorted(set(c.structure.tolist())) == stats["structures_touched"] == list(c.structures)
    # steps: a press is within the run, first pressed no later than pressed deepest; one point per cell
    assert np.all((0 <= c.first_step) & (c.first_step <= c.step) & (c.step < len(log.times)))
    assert np.all(np.diff(c.first_step) >= 0)
    assert len(np.unique(c.points_mm, axis=0)) == n
    vertices = base.wall.mesh.vertices
    assert np.isin(c.points_mm.view([("", float)] * 3), np.asarray(vertices).view([("", float)] * 3)).all()
    # a new run with the same monitor starts with no contact
    mon.reset_contact_stats()
    assert len(mon.contact_points()) == 0 and mon.contact_stats()["max_indentation_mm"] == 0.0


def test_the_thin_scope_along_the_same_path_presses_nothing(setup, tmp_path):
    mon, log, stats = _monitored(setup, 1.9)
    assert log.completed and stats["steps"] == len(log.times)
    assert stats["steps_in_contact"] == 0 and stats["max_indentation_mm"] == 0.0
    c = log.contact
    assert c is not None and len(c) == 0 and c.max_indentation_mm == 0.0 and c.structures == ()
    # "no contact" is saved too, and reads back as such
    log.save(tmp_path)
    back = ContactPoints.load(tmp_path / CONTACT_MAP_FILE)
    assert len(back) == 0 and back.points_mm.shape == (0, 3)
    assert json.loads((tmp_path / "execution.json").read_text())["contact_map"]["points"] == 0


def test_the_contact_map_is_saved_with_the_execution_and_round_trips(pressed, tmp_path):
    _, log, _ = pressed
    npz, js = log.save(tmp_path)
    assert npz.name == "execution.npz" and js.name == "execution.json"
    back = ContactPoints.load(tmp_path / CONTACT_MAP_FILE)
    for k in ContactPoints.ARRAYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(log.contact, k), err_msg=k)
    assert back.structures == log.contact.structures
    summary = json.loads(js.read_text())["contact_map"]
    assert summary == json.loads(json.dumps(log.contact.to_json()))
    assert summary["points"] == len(log.contact) and summary["max_indentation_mm"] == log.contact.max_indentation_mm
    # a run no tissue model watched has no contact map
    plain = execute(robot_cases.placed()[0], robot_cases.timed("left"), name="plain", side="left")
    assert plain.contact is None
    plain.save(tmp_path / "plain")
    assert not (tmp_path / "plain" / CONTACT_MAP_FILE).exists()
    assert "contact_map" not in plain.to_json()


def test_concatenated_runs_keep_their_structures(pressed):
    _, log, _ = pressed
    c = log.contact
    empty = ContactPoints.empty()
    both = ContactPoints.concatenate([c, empty, None, c])
    assert len(both) == 2 * len(c) and both.max_indentation_mm == c.max_indentation_mm
    assert list(both.structure) == list(c.structure) * 2
    assert len(ContactPoints.concatenate([])) == 0


def test_execute_plan_writes_the_contact_map_of_each_pass(setup, tmp_path):
    """The pass folder gets contact_map.npz from the log's own save (what the examination calls too)."""
    from endonav.robot.trajectory import insertion_trajectory
    from endonav.sim.run import execute_plan

    view = robot_cases.planning_head(0)
    short = insertion_trajectory(view, "right", depth_mm=25.0, roll_deg=0.0)
    report = execute_plan(view, {"passes": [short.to_json()]}, tmp_path, world_T_base_mm=setup.world_T_base_mm,
                          observe_fps=None)
    assert report.ok
    saved = ContactPoints.load(tmp_path / "pass_1" / CONTACT_MAP_FILE)
    contact = report.passes[0].contact
    assert len(saved) > 0 and saved.max_indentation_mm == contact["max_indentation_mm"] > 0.0
    assert list(saved.structures) == contact["structures_touched"]
    assert np.abs(robot_cases.phantom_head(0).sdf_at(saved.points_mm)).max() < 0.6
