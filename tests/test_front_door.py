"""``import endonav`` is the front door: every advertised name resolves to the function its module defines."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import endonav

STAGES = ("anatomy", "scene", "command", "endoscope", "camera", "access", "viewpoint", "planning", "robot", "sim",
          "exam", "evaluation", "web")


def test_front_door_names_are_the_modules_own():
    from endonav.planning.pass_plan import plan_pass
    from endonav.viewpoint.select import target_viewpoint

    assert endonav.plan_pass is plan_pass
    assert endonav.target_viewpoint is target_viewpoint
    for name in endonav.__all__:
        assert getattr(endonav, name) is not None, name


@pytest.mark.parametrize("stage", STAGES)
def test_each_stage_re_exports_what_it_lists(stage):
    package = importlib.import_module(f"endonav.{stage}")
    assert package.__all__, stage
    for name in package.__all__:
        value = getattr(package, name)
        if callable(value):  # constants (FACE_CHECK_MM) have no module of their own
            assert value.__module__.startswith(f"endonav.{stage}."), (stage, name, value.__module__)
    assert set(package.__all__) <= set(dir(package))


def test_a_package_lists_each_name_once_and_every_listed_name_is_public():
    for stage in STAGES:
        package = importlib.import_module(f"endonav.{stage}")
        assert len(set(package.__all__)) == len(package.__all__), stage
        assert all(not n.startswith("_") for n in package.__all__), stage


@pytest.mark.parametrize("stage", STAGES)
def test_no_exported_name_is_also_a_submodule(stage):
    # importing endonav.<stage>.<name> would replace the package's attribute by that module
    package = importlib.import_module(f"endonav.{stage}")
    folder = Path(package.__file__).parent
    assert not {n for n in package.__all__ if (folder / f"{n}.py").exists()}


def test_front_door_survives_importing_the_modules_behind_it():
    import endonav.command.interpret  # noqa: F401  (binds endonav.command.interpret to the module)

    assert callable(endonav.interpret) and endonav.interpret.__module__ == "endonav.command.interpret"


def test_unknown_names_are_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'plan_everything'"):
        endonav.plan_everything  # noqa: B018


def test_import_endonav_stays_cheap():
    # The CLI imports every stage package at start-up: none of them may pull in the heavy libraries.
    code = ("import sys, endonav, endonav.anatomy, endonav.planning, endonav.robot, endonav.viewpoint; "
            "print(sorted(m for m in ('pinocchio', 'trimesh', 'embreex', 'skimage') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
