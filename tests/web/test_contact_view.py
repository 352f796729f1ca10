"""The viewer colours the wall where the scope presses: the executed run's contact points, by indentation."""

from __future__ import annotations

import numpy as np
from tests.robot import robot_cases

from endonav.sim.monitor import ContactPoints
from endonav.web.app import contact_markdown
from endonav.web.scene3d import CONTACT_OFFSET_MM, contact_cloud, contact_colors


def _contact(n=5):
    p = np.c_[np.arange(n, dtype=float), np.zeros(n), np.zeros(n)]
    z = np.zeros(n, np.int64)
    return ContactPoints(p, np.tile([0.0, 0.0, 1.0], (n, 1)), np.linspace(0.2, 1.4, n), z, ("septum",),
                         np.arange(n) + 10, np.arange(n))


def test_contact_colours_run_from_a_light_touch_to_the_limit():
    c = contact_colors(np.array([0.0, 0.5, 1.0, 3.0]), 1.0)
    assert c.dtype == np.uint8 and c.shape == (4, 3)
    assert np.array_equal(c[2], c[3])  # beyond the limit: the limit's colour
    assert int(c[2].sum()) > int(c[1].sum()) > int(c[0].sum())  # plasma: deeper is brighter
    assert np.all(c.max(1).astype(int) - c.min(1) > 60)  # never grey, unlike the untouched wall


def test_the_cloud_sits_off_the_wall_and_grows_as_the_run_plays():
    c = _contact()
    p, col = contact_cloud(c, 1.0)
    assert p.dtype == np.float32 and p.shape == (5, 3) and col.shape == (5, 3)
    np.testing.assert_allclose(p, c.points_mm + [0, 0, CONTACT_OFFSET_MM], atol=1e-6)
    np.testing.assert_array_equal(col, contact_colors(c.indentation_mm, 1.0))
    p2, col2 = contact_cloud(c, 1.0, upto_step=2)  # pressed first at steps 0, 1, 2 by then
    assert len(p2) == 3 and np.array_equal(col2, col[:3])
    assert len(contact_cloud(ContactPoints.empty(), 1.0)[0]) == 0


def test_contact_text():
    assert contact_markdown(None, 1.0) == ""
    assert "none" in contact_markdown(ContactPoints.empty(), 1.0)
    text = contact_markdown(_contact(), 1.0)
    assert "5 wall points" in text and "1.40 mm" in text and "septum" in text


def test_an_executed_run_colours_the_wall_where_it_pressed(viewer):
    """The demo head's insertion (the 4 mm scope along the left floor passage) run through the viewer."""
    poses = list(robot_cases.insertion("left").poses)
    speed = viewer.playback_speed
    viewer.playback_speed = 60.0
    out = {}
    try:
        assert viewer.runner.wait_idle(60)
        viewer.gui_side.value, viewer.gui_optics.value = "left", "0°"
        assert viewer.runner.wait_idle(60) and viewer.state.side == "left" and viewer.state.optics_deg == 0.0
        viewer.state.q = None
        done = viewer.runner.submit("insertion", lambda ctx: out.setdefault("r", viewer._run(ctx, poses, "insertion")))
        assert done is not None and done.wait(300)
        assert viewer.runner.status.error is None, viewer.runner.status.error
        r = out["r"]
        assert r.completed and r.contact["max_indentation_mm"] > 0
        c = viewer.contact
        assert c is r.log.contact and len(c) > 50 and c.max_indentation_mm == r.contact["max_indentation_mm"]
        h = viewer.contact_handle
        assert h is not None and h.visible
        np.testing.assert_allclose(h.points, c.points_mm + CONTACT_OFFSET_MM * c.normals, atol=1e-4)
        np.testing.assert_array_equal(h.colors, contact_colors(c.indentation_mm, viewer.max_indentation_mm))
        assert viewer.max_indentation_mm == 1.0  # the default safety model's limit tops the scale
        assert f"{len(c)} wall points pressed" in viewer.gui_contact_text.content
        viewer.gui_contact.value = False
        assert not viewer.contact_handle.visible
        viewer.gui_contact.value = True
        assert viewer.contact_handle.visible
    finally:
        viewer.playback_speed = speed
        viewer.gui_contact.value = True
        assert viewer.runner.wait_idle(60)
        viewer.gui_side.value = "right"  # a side change withdraws: the run's contact goes with it
        viewer.gui_side.value = "left"
        assert viewer.runner.wait_idle(60)
    assert viewer.contact is None and viewer.contact_handle is None and viewer.gui_contact_text.content == ""
    np.testing.assert_allclose(viewer.state.pose.position_mm, viewer.home("left", 0.0).position_mm)
