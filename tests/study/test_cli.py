"""``endonav cohort``: every bad input is one ``error:`` line and exit code 2, before any work."""

from __future__ import annotations

import json
import socket
import time

import pytest

from endonav.study.spec import HeadEntry, parse_heads, parse_seeds
from tests.cli_checks import one_line_error, run_cli


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("spec, fragment", [
    ("phantom:", "no seeds"),
    ("phantom:5-2", "runs backwards"),
    ("phantom:1,,2", "empty item"),
    ("phantom:1,x", "'x' is not a seed"),
    ("phantom:-3", "'-3' is not a seed"),
    ("nothing", "no such folder or manifest"),
    ("", "--heads is empty"),
])
def test_bad_heads_spec(capsys, tmp_path, spec, fragment):
    rc, out, err = run_cli(capsys, "cohort", "--heads", spec, "--out", tmp_path / "study")
    one_line_error(rc, err, fragment)
    assert not (tmp_path / "study").exists()


def test_manifest_rows_are_checked(capsys, tmp_path):
    (tmp_path / "h").mkdir()
    (tmp_path / "h" / "anatomy.json").write_text("{}")
    cases = [
        ("head,sides\nphantom:1,left\nmissing_head,\n", "row 3: head 'missing_head' does not exist"),
        ("head\n", "lists no heads"),
        ("", "manifest is empty"),
        ("name\nphantom:1\n", "no 'head' column"),
        ("head,side\nphantom:1,left\n", "unknown column 'side'"),
        ("head,sides\nphantom:1,up\n", "row 2: sides 'up'"),
        ("head\nh\nh/\n", "row 3: head 'h/' is listed already in row 2"),
        ("head\nphantom:x\n", "row 2: bad --head"),
    ]
    for k, (text, fragment) in enumerate(cases):
        manifest = tmp_path / f"m{k}.csv"
        manifest.write_text(text)
        rc, out, err = run_cli(capsys, "cohort", "--heads", manifest, "--out", tmp_path / "study")
        one_line_error(rc, err, fragment)
    assert not (tmp_path / "study").exists()


@pytest.mark.parametrize("options, fragment", [
    (("--scope", "9/9"), "--scope"),
    (("--sides", "middle"), "--sides 'middle'"),
    (("--sides", ""), "--sides"),
    (("--workers", "0"), "--workers must be a whole number >= 1"),
    (("--workers", "two"), "--workers"),
    (("--scheduler", "nowhere"), "is not a scheduler address"),
    (("--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"), "leave --workers out"),
    (("--arm", "ur5"), "ur5"),
])
def test_bad_options(capsys, tmp_path, options, fragment):
    rc, out, err = run_cli(capsys, "cohort", "--heads", "phantom:0-2", "--out", tmp_path / "study", *options)
    one_line_error(rc, err, fragment)
    assert not (tmp_path / "study").exists()


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:{port}", "tcp://no-such-host.invalid:8786"])
def test_unreachable_scheduler_fails_fast(capsys, tmp_path, address):
    address = address.format(port=_free_port())
    t0 = time.monotonic()
    rc, out, err = run_cli(capsys, "cohort", "--heads", "phantom:0-2", "--out", tmp_path / "study",
                           "--scheduler", address)
    assert time.monotonic() - t0 < 10
    one_line_error(rc, err, f"--scheduler {address}: cannot reach a Dask scheduler")
    assert not (tmp_path / "study").exists()


def _cohort_at(capsys, tmp_path, server):
    """``endonav cohort`` with ``--scheduler`` at the listening ``server``; checks it ends within 10 s.
    Returns (rc, stderr, address)."""
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    t0 = time.monotonic()
    rc, _, err = run_cli(capsys, "cohort", "--heads", "phantom:0", "--out", tmp_path / "study", "--scheduler", address)
    assert time.monotonic() - t0 < 10
    return rc, err, address


def test_silent_scheduler_times_out_within_10_s(capsys, tmp_path):
    """Something listens but never answers: the connection timeout ends the wait."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(4)
        rc, err, address = _cohort_at(capsys, tmp_path, server)
    one_line_error(rc, err, f"--scheduler {address}")


def test_out_must_be_new_empty_or_a_study(capsys, tmp_path):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    rc, out, err = run_cli(capsys, "cohort", "--heads", "phantom:0", "--out", tmp_path / "busy")
    one_line_error(rc, err, "holds no cohort study")
    (tmp_path / "file").write_text("x")
    rc, out, err = run_cli(capsys, "cohort", "--heads", "phantom:0", "--out", tmp_path / "file")
    one_line_error(rc, err, "is a file")


def test_a_study_with_other_settings_is_not_continued(capsys, tmp_path):
    from endonav.exam.protocol import load_protocol
    from endonav.exam.run import ExamConfig
    from endonav.study.cohort import FORMAT, _settings

    study = tmp_path / "study"
    study.mkdir()
    settings = _settings("2.7/0", ["left", "right"], "auto", ExamConfig(), load_protocol())
    (study / "cohort.json").write_text(json.dumps({"format": FORMAT, "settings": settings, "heads": {}}))
    rc, out, err = run_cli(capsys, "cohort", "--heads", "phantom:0", "--out", study, "--scope", "4.0/0")
    one_line_error(rc, err, "other settings (scope differs)")


def test_spec_forms(tmp_path):
    assert parse_seeds("1,4,7-9", "x") == [1, 4, 7, 8, 9]
    assert [h.head for h in parse_heads("phantom:0-99")] == [f"phantom:{k}" for k in range(100)]
    assert parse_heads("phantom: 3 , 1-2,2") == [HeadEntry("phantom:3", "phantom-3"), HeadEntry("phantom:1", "phantom-1"),
                                                 HeadEntry("phantom:2", "phantom-2")]
    # a folder of heads: saved head folders and label volumes, in name order; other files are not heads
    for name in ("b", "a"):
        (tmp_path / "heads" / name).mkdir(parents=True)
        (tmp_path / "heads" / name / "anatomy.json").write_text("{}")
    (tmp_path / "heads" / "c.nii.gz").write_bytes(b"")
    (tmp_path / "heads" / "notes.txt").write_text("")
    got = parse_heads(str(tmp_path / "heads"))
    assert [h.name for h in got] == ["a", "b", "c"]
    assert got[0].head == str((tmp_path / "heads" / "a").resolve())
    # a manifest: paths relative to it, per-head sides, names made unique
    (tmp_path / "other" / "a").mkdir(parents=True)
    (tmp_path / "other" / "a" / "anatomy.json").write_text("{}")
    m = tmp_path / "m.csv"
    m.write_text('head,sides,labelmap\nheads/a,"left,right",\nother/a,right,\ndemo,,\nheads/c.nii.gz,,nasalseg\n')
    got = parse_heads(str(m))
    assert [(h.name, h.sides, h.labelmap) for h in got] == [
        ("a", ("left", "right"), None), ("a-2", ("right",), None), ("phantom-0", None, None),
        ("c", None, "nasalseg")]


def test_a_server_that_is_not_dask_is_named_so(capsys, tmp_path):
    """Something answers, but not as Dask does (an HTTP server): a one-line error saying so, within seconds."""
    import threading

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(4)

        def answer():  # every connection (the reachability probe's, then the handshake's)
            while True:
                try:
                    conn, _ = server.accept()
                except OSError:  # closed: the test is over
                    return
                with conn:
                    conn.settimeout(2.0)
                    try:
                        conn.recv(1024)
                        conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n" * 4)
                    except OSError:
                        pass

        threading.Thread(target=answer, daemon=True).start()
        rc, err, address = _cohort_at(capsys, tmp_path, server)
    one_line_error(rc, err, f"--scheduler {address}: what answered there is not a Dask scheduler")
    assert not (tmp_path / "study").exists()
