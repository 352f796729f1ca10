"""The camera on the demo head: what the left cavity shows, nostril rays, the CLI."""

import numpy as np
import pytest
from PIL import Image

from endonav.camera.backward import backward_view
from endonav.camera.observe import observe
from endonav.camera.render import render_view
from endonav.cli.main import main
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import ScopePose

def mt_centre(head, side="left"):
    w = head.wall
    return w.mesh.triangles_center[w.faces_of(f"middle_turbinate_{side}")].mean(0)


def tip_in_front_of_mt(head):
    """A left-cavity point ~17 mm anterior and ~8 mm below the middle turbinate, with >= 2 mm clearance.

    (On the demo head this is about (-8, -20.5, 23.5), where docs/view_demo_middle_turbinate.png was taken.)
    """
    mt = mt_centre(head)
    want = mt + [0.0, 17.0, -8.0]
    ijk = np.argwhere(head.labels == head.entry("nasal_cavity", "left").id)
    p = head.voxel_to_world(ijk)
    p = p[np.linalg.norm(p - want, axis=1) < 6.0]
    p = p[head.sdf_at(p) >= 2.0]
    assert len(p), "no clear left-cavity point in front of the middle turbinate"
    return p[np.argmin(np.linalg.norm(p - want, axis=1))]


@pytest.fixture(scope="module")
def TIP(demo_head):
    return tip_in_front_of_mt(demo_head)


def test_left_cavity_view_shows_middle_turbinate_and_septum_and_nothing_of_the_right(demo_head, TIP):
    assert demo_head.sdf_at(TIP[None])[0] > 2.0
    v = render_view(demo_head, ScopePose.looking_at(TIP, mt_centre(demo_head)))
    frac = v.pixel_fraction()
    assert frac["middle_turbinate_left"] > 0.1 and frac["septum"] > 0.1
    assert not any(k.endswith("_right") for k in frac)  # the septum hides the right cavity
    # The middle turbinate fills the image centre; the septum (medial, patient's right) is on the image left.
    K = v.intrinsics
    c = v.structure[int(K.cy) - 5:int(K.cy) + 6, int(K.cx) - 5:int(K.cx) + 6]
    assert (c == v.keys.index("middle_turbinate_left")).mean() > 0.9
    cols = np.nonzero(v.structure == v.keys.index("septum"))[1]
    assert np.median(cols) < K.cx
    # Depth agrees with the signed distance field: hit points lie on the air-tissue boundary.
    pts = v.point_mm[v.hit][::50]
    assert np.abs(demo_head.sdf_at(pts)).max() < 0.6


def test_observations_from_the_left_cavity_are_left_or_shared(demo_head, TIP):
    target = mt_centre(demo_head)
    poses = [ScopePose.looking_at(TIP + [0, dy, 0], target, roll_deg=r, optics_deg=o)
             for dy, r, o in ((0, 0, 0), (-3, 90, 30), (3, -45, 30))]
    obs = observe(demo_head, poses, CameraIntrinsics.default().scaled(0.25))
    seen = obs.pixel_counts()
    assert "middle_turbinate_left" in seen and "septum" in seen
    assert not any(k.endswith("_right") for k in seen)
    assert obs.radius_norm.max() <= 1 and set(np.unique(obs.pose_index)) == {0, 1, 2}


def test_backward_view_rays_through_the_nostril_give_free_shaft_lines(demo_head, TIP):
    n = demo_head.nostrils["left"]
    v = backward_view(demo_head, TIP, n, resolution=64, margin_mm=0.5)
    axes = v.shaft_axes()
    assert len(axes) > 5
    for u in axes:
        s = ((n.center_mm - TIP) @ n.normal) / (-u @ n.normal)
        assert s > 0
        crossing = TIP - s * u
        assert n.contains(crossing[None], margin_mm=0.5)[0]
        line = TIP[None] - np.linspace(0, s, 60)[:, None] * u[None]
        assert demo_head.sdf_at(line).min() > -0.5  # straight shaft stays in the airway (mesh vs sdf slack)


def test_view_command_writes_colour_labels_and_depth(tmp_path, capsys, demo_head, TIP):
    look = ",".join(f"{x:.2f}" for x in mt_centre(demo_head))
    tip = ",".join(f"{x:g}" for x in TIP)
    out, depth = tmp_path / "v.png", tmp_path / "d.png"
    assert main(["view", "--head", "demo", f"--tip={tip}", f"--look={look}", "--scope", "30", "--roll", "20",
                 "--labels", "--depth", str(depth), "--out", str(out)]) == 0
    assert "middle_turbinate_left" in capsys.readouterr().out
    assert Image.open(out).size[0] > 256 and Image.open(depth).mode.startswith("I")
    assert main(["view", "--head", "demo", "--tip=0,-40,60", f"--look={look}", "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith("error: --tip 0,-40,60 is inside tissue")
