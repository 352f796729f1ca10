"""No huge-page advice for NumPy's arrays (endonav.hugepages): off inside the block and the caller's setting
after, inherited by a forked child, and the command line's and the test suite's default unless the user set one."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from endonav.exam.bounds import BoundsInBackground
from endonav.hugepages import HUGEPAGE_VARIABLE, _setter, no_hugepage_advice


def _advice() -> bool:
    """NumPy's current setting (reading it means setting it: put back at once)."""
    set_advice = _setter()
    now = set_advice(True)
    set_advice(now)
    return bool(now)


def test_the_block_turns_the_advice_off_and_gives_the_caller_its_setting_back():
    set_advice = _setter()
    for caller in (True, False):
        set_advice(caller)
        with no_hugepage_advice():
            assert _advice() is False
        assert _advice() is caller


def test_the_setting_is_put_back_when_the_block_raises():
    set_advice = _setter()
    set_advice(True)
    try:
        with no_hugepage_advice():
            raise KeyError("inside")
    except KeyError:
        pass
    assert _advice() is True
    set_advice(False)


def test_a_child_forked_inside_the_block_has_no_advice():
    _setter()(True)
    with no_hugepage_advice():
        bounds = BoundsInBackground()
        bounds.start({"left": _advice})
        advice, _ = bounds.result("left")
    assert bounds.mode == "process" and advice is False
    _setter()(False)


_PROBE = "import endonav.cli.main, json, os, numpy; print(json.dumps(os.environ.get('NUMPY_MADVISE_HUGEPAGE')))"
_ADVICE = ("import endonav.cli.main, json; from numpy._core import multiarray as m; a = m._set_madvise_hugepage(True); "
           "print(json.dumps(a))")


def _fresh_process(code: str, env: dict):
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_the_command_line_asks_numpy_for_no_advice_and_numpy_obeys():
    env = {k: v for k, v in os.environ.items() if k != HUGEPAGE_VARIABLE}
    assert _fresh_process(_PROBE, env) == "0"
    assert _fresh_process(_ADVICE, env) is False


def test_a_setting_the_user_made_is_kept():
    env = {**os.environ, HUGEPAGE_VARIABLE: "1"}
    assert _fresh_process(_PROBE, env) == "1"
    assert _fresh_process(_ADVICE, env) is True
