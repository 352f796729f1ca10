import numpy as np
import pytest

from endonav.anatomy.model import Anatomy
from endonav.errors import EndoNavError
from endonav.scene.frames import cavity_frames
from tests.scene.synthetic import synthetic_head


def test_frame_axes_point_the_anatomical_ways_on_both_sides(synth_head):
    frames = cavity_frames(synth_head)
    for side, sx in (("left", -1), ("right", 1)):
        f = frames[side]
        assert f.axis("EN") @ [0, -1, 0] > 0.99  # entry (anterior) → nasopharynx (posterior)
        assert f.axis("LS") @ [-sx, 0, 0] > 0.99  # lateral → septal = toward the midline
        assert f.axis("RF") @ [0, 0, -1] > 0.99  # roof → floor = inferior
        np.testing.assert_allclose(f.axes @ f.axes.T, np.eye(3), atol=1e-9)
        assert f.center_mm[0] * sx > 0
        # the cavity is long, tall and narrow
        assert f.radius_mm("EN") > f.radius_mm("RF") > f.radius_mm("LS")
        # normalized coordinates round-trip
        u = np.array([[0.3, -0.5, 0.9]])
        np.testing.assert_allclose(f.normalized(f.point_mm(u)), u, atol=1e-12)
        assert f.direction("floor") @ [0, 0, -1] > 0.99


def test_frames_do_not_depend_on_pca_order(synth_head):
    """A cavity taller than it is long keeps EN entry→nasopharynx (the principal order swaps)."""
    a = synth_head
    labels = a.labels
    # Stretch z by 3: the cavity becomes 120 mm tall and 80 mm long.
    affine = a.affine @ np.diag([1.0, 1.0, 3.0, 1.0])
    stretched = Anatomy(labels, affine, a.label_table, {}, {}, {})
    f = cavity_frames(stretched)["left"]
    assert f.radius_mm("RF") > f.radius_mm("EN")
    assert f.axis("EN") @ [0, -1, 0] > 0.99 and f.axis("RF") @ [0, 0, -1] > 0.99


def test_nasalseg_style_anatomy_without_nostrils_or_septum_still_gets_frames():
    a = synthetic_head(nasalseg=True, with_meshes=False)
    frames = cavity_frames(a)
    for side, sx in (("left", -1), ("right", 1)):
        assert frames[side].axis("EN") @ [0, -1, 0] > 0.95
        assert frames[side].axis("LS") @ [-sx, 0, 0] > 0.95
        assert frames[side].axis("RF") @ [0, 0, -1] > 0.95


def test_head_without_any_cavity_is_a_clear_error(synth_head):
    a = synth_head
    keep = tuple(e for e in a.label_table if e.structure != "nasal_cavity")
    labels = np.where(np.isin(a.labels, [e.id for e in keep]), a.labels, 0)
    with pytest.raises(EndoNavError, match="no nasal cavity"):
        cavity_frames(Anatomy(labels, a.affine, keep, {}, {}, {}))
