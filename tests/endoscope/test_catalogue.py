"""The scope catalogue: ``--scope DIAMETER/ANGLE`` parsing, intrinsics that match the field of view, and every
command taking ``--scope 2.7/30`` and recording it."""

import json
import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.catalogue import (
    CATALOGUE,
    DIAMETERS_MM,
    SCOPE_HELP,
    SOURCES,
    catalogue_scope,
    scope_from_spec,
)
from endonav.endoscope.scope import SUPPORTED_OPTICS_DEG, Endoscope
from endonav.errors import EndoNavError
from tests.cli_checks import one_line_error, run_cli

EXPECTED = "--scope must be DIAMETER/ANGLE from 4.0, 2.7, 1.9 mm and 0, 30, 45, 70°, or 0|30"


# ------------------------------------------------------------------ parsing
@pytest.mark.parametrize("spec, diameter, optics, length", [
    ("4.0/30", 4.0, 30.0, 175.0),
    ("2.7/0", 2.7, 0.0, 180.0),
    ("1.9/70", 1.9, 70.0, 100.0),
    ("4/45", 4.0, 45.0, 175.0),
    (" 2.7 / 30 ", 2.7, 30.0, 180.0),
    ("2.7mm/30°", 2.7, 30.0, 180.0),
    ("0", 4.0, 0.0, 175.0),  # the old forms: an optics angle alone is the 4 mm scope
    ("30", 4.0, 30.0, 175.0),
    ("30.0", 4.0, 30.0, 175.0),
    (0, 4.0, 0.0, 175.0),  # run_exam_cli's callers pass the old number
    (30.0, 4.0, 30.0, 175.0),
])
def test_specs_name_catalogue_scopes(spec, diameter, optics, length):
    s = scope_from_spec(spec)
    assert (s.diameter_mm, s.optics_deg, s.working_length_mm) == (diameter, optics, length)
    assert s.model == f"{diameter:.1f}/{optics:g}" and scope_from_spec(s.model) == s


@pytest.mark.parametrize("spec", ["5/10", "45", "70", "-30", "", "4.0/", "/30", "2.7/30/1", "4.0/60", "3.0/30",
                                  "nan", "inf/30", "4,0/30", "3_0", "2.7/30 mm", "4.0/30\nrm -rf /", 45])
def test_bad_specs_are_one_line_errors_naming_what_is_expected(spec):
    with pytest.raises(EndoNavError) as exc:
        scope_from_spec(spec)
    msg = str(exc.value)
    assert msg.startswith(EXPECTED) and msg.endswith(f"; got {str(spec)!r}") and "\n" not in msg


def test_the_option_is_named_in_the_message():
    with pytest.raises(EndoNavError, match=r"^--optics must be DIAMETER/ANGLE .*; got '5/10'$"):
        catalogue_scope("5/10", "--optics")


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(DIAMETERS_MM), st.sampled_from(SUPPORTED_OPTICS_DEG),
       st.sampled_from(["{d:.1f}/{a:g}", "{d:g}/{a:g}", "{d:.2f}/{a:.1f}", " {d:.1f} / {a:g}° ", "{d:.1f}mm/{a:g}"]))
def test_every_written_form_of_a_catalogue_scope_parses_to_it(d, a, form):
    s = scope_from_spec(form.format(d=d, a=a))
    assert (s.diameter_mm, s.optics_deg) == (d, a)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=12), st.from_regex(r"\A[0-9. ]{0,4}/[0-9. °]{0,4}\Z"),
                 st.floats(allow_nan=True), st.integers(-100, 100)))
def test_any_value_is_a_catalogue_scope_or_one_line_error(spec):
    try:
        s = scope_from_spec(spec)
    except EndoNavError as exc:
        msg = str(exc)
        assert msg.startswith(EXPECTED) and "\n" not in msg and "\r" not in msg
        return
    assert s.model in CATALOGUE and scope_from_spec(s.model) == s


# ------------------------------------------------------------------ the catalogue's figures
def test_the_catalogue_holds_three_diameters_with_four_optics_each():
    assert SUPPORTED_OPTICS_DEG == (0.0, 30.0, 45.0, 70.0)
    assert sorted(CATALOGUE) == sorted(f"{d:.1f}/{a:g}" for d in (4.0, 2.7, 1.9) for a in (0, 30, 45, 70))
    for entry in CATALOGUE.values():
        assert entry.sources and set(entry.sources) <= set(SOURCES), entry.spec
        assert entry.assumptions and entry.description
        assert entry.endoscope().to_json()["model"] == entry.spec


def test_the_4mm_scope_keeps_its_values():
    """``--scope 0`` is the scope the commands used before the catalogue: same shaft, length and camera."""
    old = Endoscope()
    new = scope_from_spec("0")
    assert (new.diameter_mm, new.working_length_mm, new.optics_deg, new.fov_deg) == \
           (old.diameter_mm, old.working_length_mm, old.optics_deg, old.fov_deg)
    assert new.intrinsics == old.intrinsics == CameraIntrinsics.default()


@pytest.mark.parametrize("spec", sorted(CATALOGUE))
def test_intrinsics_match_the_field_of_view(spec):
    """A point at half the field of view off the optical axis lands on the image circle's edge, inside the image."""
    entry = CATALOGUE[spec]
    K = entry.intrinsics
    assert K == entry.endoscope().intrinsics and K.fov_deg == pytest.approx(entry.fov_deg)
    assert K.fx == K.fy == pytest.approx(K.aperture_radius_px / math.tan(math.radians(entry.fov_deg / 2)))
    half = math.radians(entry.fov_deg / 2)
    for azimuth in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        p = np.array([math.sin(half) * math.cos(azimuth), math.sin(half) * math.sin(azimuth), math.cos(half)])
        u, v = K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy
        assert K.radius_norm(np.array([u, v]))[0] == pytest.approx(1.0)
        assert 0 <= u <= K.width - 1 and 0 <= v <= K.height - 1
    inside = np.array([0.0, math.sin(0.99 * half), math.cos(0.99 * half)])
    assert K.radius_norm(np.array([K.fx * inside[0] / inside[2] + K.cx, K.fy * inside[1] / inside[2] + K.cy]))[0] < 1


def test_scope_json_round_trip_keeps_the_model():
    s = scope_from_spec("1.9/45")
    d = s.to_json()
    assert d == {"model": "1.9/45", "diameter_mm": 1.9, "working_length_mm": 100.0, "optics_deg": 45.0,
                 "fov_deg": 70.0}
    assert Endoscope.from_json(d) == s
    assert Endoscope.from_json({"optics_deg": 30}) == Endoscope(optics_deg=30)  # older files: no model, no field
    with pytest.raises(EndoNavError, match="model must be a string"):
        Endoscope.from_json({"model": 4})


def test_the_help_text_is_written_once():
    from endonav.cli.main import build_app
    import typer

    app = typer.main.get_command(build_app())
    for name in ("exam", "viewpoint", "view", "plan"):
        (opt,) = [p for p in app.commands[name].params if "--scope" in p.opts]
        assert opt.help == SCOPE_HELP, name


# ------------------------------------------------------------------ every command takes --scope 2.7/30
@pytest.mark.parametrize("argv", [
    ["view", "--tip", "1,2,3", "--look", "0,0,0"],
    ["viewpoint", "look up", "--side", "left"],
    ["plan", "--goal=-8,-40,10", "--side", "left"],
    ["exam", "--out", "{t}/exam"],
])
def test_every_command_refuses_a_bad_scope_before_the_work(capsys, tmp_path, argv):
    rc, _, err = run_cli(capsys, *[a.format(t=tmp_path) for a in argv], "--scope", "5/10",
                         "--head", tmp_path / "nohead")  # a head error would mean the scope was checked too late
    one_line_error(rc, err, f"{EXPECTED}; got '5/10'")


def test_view_renders_with_the_scope_and_records_it(capsys, tmp_path, demo_head):
    nostril = demo_head.nostrils["left"]
    tip, look = nostril.center_mm - 6 * nostril.normal, nostril.center_mm - 30 * nostril.normal  # inside the nose
    rc, _, err = run_cli(capsys, "view", "--head", "demo", f"--tip={','.join(map(str, tip))}",
                         f"--look={','.join(map(str, look))}", "--scope", "1.9/30", "--out", tmp_path / "v.png",
                         "--json", tmp_path / "v.json")
    assert rc == 0, err
    d = json.loads((tmp_path / "v.json").read_text())
    assert d["scope"]["model"] == "1.9/30" and d["pose"]["optics_deg"] == 30
    assert d["intrinsics"]["fov_deg"] == pytest.approx(70.0)  # the 1.9 mm scope's camera, not the default


def test_viewpoint_uses_the_scope_and_records_it(capsys):
    rc, out, err = run_cli(capsys, "viewpoint", "look up", "--head", "demo", "--side", "left", "--scope", "2.7/30",
                           "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["scope"] == scope_from_spec("2.7/30").to_json()
    assert d["viewpoints"][0]["pose"]["optics_deg"] == 30


@pytest.mark.parametrize("spec", ["2.7/30", "4.0/70"])
def test_plan_and_execute_carry_the_scope(capsys, tmp_path, spec):
    plan = tmp_path / "plan.json"
    rc, out, err = run_cli(capsys, "plan", "look up", "--side", "left", "--head", "demo", "--scope", spec,
                           "--out", plan, "--json")
    assert rc == 0, err
    scope = scope_from_spec(spec).to_json()
    assert json.loads(out)["scope"] == scope and json.loads(plan.read_text())["scope"] == scope
    if spec != "2.7/30":
        return
    rc, _, err = run_cli(capsys, "execute", plan, "--out", tmp_path / "run", "--head", "demo", "--fps", "0")
    assert rc == 0, err
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["robot"]["endoscope"] == scope


def test_plan_keeps_its_older_optics_and_diameter_options(capsys, tmp_path):
    plan = tmp_path / "plan.json"
    rc, _, err = run_cli(capsys, "plan", "look up", "--side", "left", "--head", "demo", "--optics", "30",
                         "--diameter", "3.0", "--out", plan)
    assert rc == 0, err
    assert json.loads(plan.read_text())["scope"] == Endoscope(diameter_mm=3.0, optics_deg=30).to_json()


def test_exam_examines_with_the_scope_and_records_it(capsys, tmp_path):
    proto = tmp_path / "p.yaml"
    proto.write_text(yaml.safe_dump({"name": "short", "passes": [{"name": "choana",
                                                                  "commands": ["go to the choana"]}]}))
    out = tmp_path / "exam"
    rc, _, err = run_cli(capsys, "exam", "--head", "demo", "--out", out, "--sides", "right", "--protocol", proto,
                         "--no-upper-bound", "--view-search", "light", "--scope", "2.7/30", "--json")
    assert rc in (0, 1), err  # 1: a pass the robot could not serve (recorded), not a refused option
    state = json.loads((out / "exam.json").read_text())
    assert {k: state["scope"][k] for k in ("diameter_mm", "optics_deg")} == {"diameter_mm": 2.7, "optics_deg": 30}


def test_the_viewer_offers_every_optics_angle():
    pytest.importorskip("viser")
    from endonav.web.app import OPTICS

    assert OPTICS == {"0°": 0.0, "30°": 30.0, "45°": 45.0, "70°": 70.0}
