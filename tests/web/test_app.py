"""The viewer's actions without a browser: rejection, speech, side/scope change, protocol pass, coverage.

(The browser test drives typing → plan → execute through the page.)
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from endonav.exam.protocol import parse_protocol


def run(event, timeout_s: float = 120.0) -> None:
    assert event is not None, "the job was not queued"
    assert event.wait(timeout_s), "the job did not finish"


def test_a_rejected_command_shows_the_reason_and_plans_nothing(viewer):
    run(viewer.submit_command("inspect the left kidney"))
    assert viewer.gui_result.content.startswith("**Rejected**: the kidney is outside the nasal cavity")
    assert viewer.runner.status.error.startswith("the kidney is outside")
    assert viewer.state.planned == [] and viewer.gui_execute.disabled
    run(viewer.execute())
    assert viewer.runner.status.error.startswith("nothing planned to execute")


@pytest.mark.skipif(shutil.which("espeak-ng") is None or shutil.which("sox") is None,
                    reason="needs espeak-ng and sox to synthesize the spoken command")
def test_an_uploaded_wav_is_transcribed_and_planned(viewer, tmp_path):
    raw, wav = tmp_path / "raw.wav", tmp_path / "command.wav"
    subprocess.run(["espeak-ng", "-v", "en-us", "-s", "150", "-w", str(raw), "inspect the left middle turbinate"],
                   check=True, capture_output=True)
    subprocess.run(["sox", str(raw), "-r", "16000", "-c", "1", "-b", "16", str(wav)], check=True, capture_output=True)
    run(viewer.submit_wav("command.wav", wav.read_bytes()))
    assert viewer.runner.status.error is None, viewer.runner.status.error
    assert viewer.gui_command.value == "inspect the left middle turbinate"
    assert viewer.gui_result.content.startswith("**Objective**: inspect the left middle turbinate")
    planned = viewer.state.planned
    assert planned and np.allclose(planned[0].position_mm, viewer.state.pose.position_mm)
    assert "safe" in viewer.gui_path.content and not viewer.gui_execute.disabled
    # noise is no command
    subprocess.run(["sox", "-n", "-r", "16000", "-c", "1", "-b", "16", str(wav), "synth", "2", "whitenoise",
                    "vol", "0.5"], check=True, capture_output=True)
    run(viewer.submit_wav("noise.wav", wav.read_bytes()))
    assert viewer.gui_result.content == "**Rejected**: no command recognized in noise.wav"


def test_side_and_scope_changes_withdraw_to_that_nostril(viewer):
    frame = viewer.state.frame
    viewer.gui_side.value = "right"
    viewer.gui_optics.value = "30°"
    assert viewer.runner.wait_idle(60)
    st = viewer.state
    assert (st.side, st.optics_deg) == ("right", 30.0)
    assert st.pose.position_mm[0] > 0  # the right cavity is at +x (RAS)
    assert st.pose.optics_deg == 30.0 and st.planned == [] and st.q is None
    assert st.frame > frame and "30° optics" in viewer.gui_pose.content
    viewer.gui_side.value = "left"
    viewer.gui_optics.value = "0°"
    assert viewer.runner.wait_idle(60)
    assert viewer.state.side == "left" and viewer.state.pose.position_mm[0] < 0


def test_a_protocol_pass_runs_and_fills_the_coverage_heatmap(viewer):
    full, speed = viewer.protocol, viewer.playback_speed
    viewer.protocol = parse_protocol({"name": "short", "passes": [
        {"name": "middle turbinate", "commands": ["inspect the middle turbinate"]}]})
    viewer.playback_speed = 20.0
    try:
        viewer.gui_coverage.value = True
        assert viewer.runner.wait_idle(10)
        before = viewer.coverage("left").observed.sum()
        run(viewer.run_protocol_pass("middle turbinate"))
        assert viewer.runner.status.error is None, viewer.runner.status.error
        assert viewer.gui_result.content.startswith("**Protocol pass** 'middle turbinate'")
        assert "inspect the middle turbinate" in viewer.gui_result.content
        cov = viewer.coverage("left")
        assert cov.observed.sum() > before and cov.n_views > 0
        assert cov.coverage()["middle_turbinate_left"] > 10.0
        assert viewer.coverage_handle is not None and viewer.coverage_handle.visible
        assert "Coverage (left" in viewer.gui_coverage_text.content
        # after the pass the scope is back at the nostril, ready for the next command
        np.testing.assert_allclose(viewer.state.pose.position_mm, viewer.home("left", 0.0).position_mm)
        run(viewer.run_protocol_pass("no such pass"))
        assert viewer.runner.status.error.startswith("unknown protocol pass 'no such pass'")
    finally:
        viewer.gui_coverage.value = False
        viewer.protocol, viewer.playback_speed = full, speed
        viewer.runner.wait_idle(10)
