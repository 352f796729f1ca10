"""A head that lacks a structure a protocol command names: the pass goes on without that command.

A head derived from one airway label (the demo phantom's air, :func:`endonav.anatomy.airway.airway_anatomy`)
has no Eustachian tube: air alone does not show it. The posterior pass ("go to the choana", "inspect the
nasopharynx", "inspect the Eustachian tube") is planned and executed with the two commands the head can
serve; the third is recorded as left out, with the interpreter's reason, in ``exam.json`` and the report.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from tests.conftest import phantom_head

from endonav.anatomy.airway import airway_anatomy
from endonav.endoscope.catalogue import scope_from_spec
from endonav.evaluation.report import passes_rows
from endonav.exam.protocol import ExamPass, Protocol
from endonav.exam.run import ExamConfig, Examination

FAST = ExamConfig(upper_bound=False, save_frames=0, extra_views=0, view_search="light")


@pytest.fixture(scope="module")
def airway_head():
    truth = phantom_head(0)
    air = np.isin(truth.labels, [e.id for e in truth.label_table if e.kind == "air" and e.structure != "exterior"])
    return airway_anatomy(air, truth.affine, source={"kind": "demo phantom's air"})


def test_a_command_naming_a_missing_structure_is_left_out_and_the_pass_goes_on(airway_head, tmp_path):
    assert not airway_head.has("eustachian_tube", "left")
    posterior = ExamPass("posterior nasal cavity", ("go to the choana", "inspect the nasopharynx",
                                                    "inspect the Eustachian tube"))
    warnings = []
    exam = Examination(airway_head, "airway", tmp_path, ("left",), Protocol("posterior", (posterior,)),
                       scope=scope_from_spec("2.7/0"), config=FAST, warn=warnings.append)
    state = exam.run()
    (record,) = state["sides"]["left"]["passes"]
    assert record.get("stage") != "interpret", record  # not refused for the missing tube
    (left_out,) = record["skipped_commands"]
    assert left_out["command"] == "inspect the Eustachian tube" and "eustachian tube" in left_out["reason"].lower()
    assert any("left out 'inspect the Eustachian tube'" in w for w in warnings)
    if record["status"] == "done":  # the two commands the head serves were planned and executed
        assert [v["objective"] for v in record["viewpoints"]] and record["execution_s"] > 0
    saved = json.loads((tmp_path / "exam.json").read_text())
    assert saved["sides"]["left"]["passes"][0]["skipped_commands"] == [left_out]
    (row,) = passes_rows(saved)[1]
    assert "left out 'inspect the Eustachian tube'" in row[4]


def test_a_pass_whose_every_structure_is_missing_is_refused_at_interpret(airway_head, tmp_path):
    only_tubes = ExamPass("tubes", ("inspect the Eustachian tube",))
    exam = Examination(airway_head, "airway", tmp_path, ("left",), Protocol("tubes", (only_tubes,)),
                       scope=scope_from_spec("2.7/0"), config=FAST, warn=lambda m: None)
    (record,) = exam.run()["sides"]["left"]["passes"]
    assert record["status"] == "refused" and record["stage"] == "interpret"
    assert "eustachian tube" in record["reason"].lower()
